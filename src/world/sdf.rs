//! The signed distance field on a grid: exact values at the nodes (from [`World`]), trilinear
//! interpolation with the analytic gradient of the interpolant, batch queries, and a cache file.
//!
//! Built in parallel by z-slabs of 8×8×8-node blocks. Each block evaluates the exact distance
//! at its center `c` and keeps only the bodies that can be nearest somewhere in the block:
//! distances are 1-Lipschitz, so a body whose box does not contain `c` and whose box distance
//! from `c` exceeds `sdf(c) + 2r` (`r` the block's half diagonal) cannot be. Node values are
//! therefore exact, not approximated by propagation.

use std::io::Read;
use std::path::{Path, PathBuf};

use nalgebra::Vector3;
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use super::geometry::World;

/// Nodes per block edge in the build.
const BLOCK: usize = 8;
/// Magic and version of the cache file layout.
const CACHE_MAGIC: &[u8; 8] = b"AERODMS1";

/// Why a field could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SdfError {
    /// The resolution is not a finite positive number.
    #[error("`resolution`: expected a finite number > 0 m, got {0}")]
    Resolution(f64),
    /// The grid would be larger than [`MAX_NODES`] or not fit in memory.
    #[error(
        "`resolution`: {resolution} m over the venue's `bounds` needs {nodes} nodes ({gib:.1} GiB); the most is {max} nodes ({max_gib:.1} GiB, and at most half of this machine's {avail_gib:.1} GiB of memory): use a coarser resolution or smaller bounds",
        max = MAX_NODES,
        max_gib = (MAX_NODES * 4) as f64 / (1u64 << 30) as f64
    )]
    TooLarge {
        /// Requested resolution.
        resolution: f64,
        /// Nodes it needs.
        nodes: u64,
        /// GiB it needs.
        gib: f64,
        /// GiB the machine has available.
        avail_gib: f64,
    },
}

/// The most nodes a field may have: 4 GiB of values (an open-air venue of 120 × 120 × 60 m at
/// 0.1 m has 0.87 G; the indoor ones have 1–25 M).
pub const MAX_NODES: u64 = 1 << 30;

/// A signed distance field sampled on a regular grid (f32 values, x fastest).
#[derive(Debug, Clone, PartialEq)]
pub struct SdfGrid {
    /// Position of node (0, 0, 0) (m).
    pub origin: Vector3<f64>,
    /// Node spacing (m).
    pub resolution: f64,
    /// Nodes along x, y, z.
    pub dims: [usize; 3],
    /// Values at the nodes (m), index `x + nx (y + ny z)`.
    pub values: Vec<f32>,
}

fn available_memory_bytes() -> u64 {
    std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("MemAvailable:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<u64>().ok())
        })
        .map_or(8 << 30, |kb| kb * 1024)
}

impl SdfGrid {
    /// Grid dimensions for a world at a resolution with padding beyond the bounds.
    pub fn layout(world: &World, resolution: f64, padding: f64) -> Result<(Vector3<f64>, [usize; 3]), SdfError> {
        if !(resolution.is_finite() && resolution > 0.0) {
            return Err(SdfError::Resolution(resolution));
        }
        let lo = world.scene.bounds.lo().add_scalar(-padding);
        let hi = world.scene.bounds.hi().add_scalar(padding);
        let dims_f: Vec<f64> = (0..3).map(|k| ((hi[k] - lo[k]) / resolution).ceil() + 1.0).collect();
        let nodes = dims_f.iter().product::<f64>();
        let bytes = nodes * 4.0;
        let avail = available_memory_bytes() as f64;
        if !nodes.is_finite() || nodes > MAX_NODES as f64 || bytes > 0.5 * avail {
            return Err(SdfError::TooLarge {
                resolution,
                nodes: nodes.min(u64::MAX as f64) as u64,
                gib: bytes / (1u64 << 30) as f64,
                avail_gib: avail / (1u64 << 30) as f64,
            });
        }
        Ok((lo, [dims_f[0] as usize, dims_f[1] as usize, dims_f[2] as usize]))
    }

    /// Builds the field from the exact geometry, on all cores.
    pub fn build(world: &World, resolution: f64, padding: f64) -> Result<SdfGrid, SdfError> {
        let (origin, dims) = Self::layout(world, resolution, padding)?;
        let [nx, ny, nz] = dims;
        let mut values = vec![0.0_f32; nx * ny * nz];
        let slab = nx * ny * BLOCK;
        let half_diag = 0.5 * (BLOCK - 1) as f64 * resolution * 3f64.sqrt();
        values.par_chunks_mut(slab).enumerate().for_each(|(bz, chunk)| {
            let z0 = bz * BLOCK;
            let z1 = (z0 + BLOCK).min(nz);
            let mut candidates = Vec::new();
            for y0 in (0..ny).step_by(BLOCK) {
                let y1 = (y0 + BLOCK).min(ny);
                for x0 in (0..nx).step_by(BLOCK) {
                    let x1 = (x0 + BLOCK).min(nx);
                    let node =
                        |x: usize, y: usize, z: usize| origin + Vector3::new(x as f64, y as f64, z as f64) * resolution;
                    let c = (node(x0, y0, z0) + node(x1 - 1, y1 - 1, z1 - 1)) * 0.5;
                    let (dc, _) = world.nearest(&c);
                    candidates.clear();
                    for i in 0..world.bodies.len() {
                        let ad = world.aabb_distance(i, &c);
                        // Inside a body's box its signed distance may be negative, so the box
                        // distance bounds nothing there: always keep it.
                        if ad == 0.0 || ad <= dc + 2.0 * half_diag {
                            candidates.push(i);
                        }
                    }
                    for z in z0..z1 {
                        for y in y0..y1 {
                            for x in x0..x1 {
                                let p = node(x, y, z);
                                let mut d = world.bounds_distance(&p);
                                for &i in &candidates {
                                    d = d.min(world.body_distance(i, &p));
                                }
                                chunk[x + nx * (y + ny * (z - z0))] = d as f32;
                            }
                        }
                    }
                }
            }
        });
        Ok(SdfGrid { origin, resolution, dims, values })
    }

    #[inline]
    fn at(&self, x: usize, y: usize, z: usize) -> f64 {
        self.values[x + self.dims[0] * (y + self.dims[1] * z)] as f64
    }

    /// Upper corner of the grid.
    pub fn extent(&self) -> Vector3<f64> {
        self.origin + Vector3::from_fn(|k, _| (self.dims[k] - 1) as f64 * self.resolution)
    }

    /// Interpolated value and its gradient at `p`. Outside the grid the value continues as the
    /// boundary value minus the distance to the grid (outside the bounds is never free).
    pub fn value_grad(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        let hi = self.extent();
        let q = Vector3::from_fn(|k, _| p[k].clamp(self.origin[k], hi[k]));
        let out = p - q;
        let g = (q - self.origin) / self.resolution;
        let mut i = [0usize; 3];
        let mut f = [0.0; 3];
        for k in 0..3 {
            let cells = self.dims[k].saturating_sub(1).max(1);
            let ik = (g[k].floor() as usize).min(cells - 1);
            i[k] = ik;
            f[k] = (g[k] - ik as f64).clamp(0.0, 1.0);
        }
        let [x, y, z] = i;
        let (x1, y1, z1) =
            ((x + 1).min(self.dims[0] - 1), (y + 1).min(self.dims[1] - 1), (z + 1).min(self.dims[2] - 1));
        let c = [
            [[self.at(x, y, z), self.at(x, y, z1)], [self.at(x, y1, z), self.at(x, y1, z1)]],
            [[self.at(x1, y, z), self.at(x1, y, z1)], [self.at(x1, y1, z), self.at(x1, y1, z1)]],
        ];
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let (fx, fy, fz) = (f[0], f[1], f[2]);
        let cz = |a: usize, b: usize| lerp(c[a][b][0], c[a][b][1], fz);
        let c00 = cz(0, 0);
        let c01 = cz(0, 1);
        let c10 = cz(1, 0);
        let c11 = cz(1, 1);
        let c0 = lerp(c00, c01, fy);
        let c1 = lerp(c10, c11, fy);
        let v = lerp(c0, c1, fx);
        let dx = (c1 - c0) / self.resolution;
        let dy = lerp(c01 - c00, c11 - c10, fx) / self.resolution;
        let dzf = |a: usize, b: usize| c[a][b][1] - c[a][b][0];
        let dz = lerp(lerp(dzf(0, 0), dzf(0, 1), fy), lerp(dzf(1, 0), dzf(1, 1), fy), fx) / self.resolution;
        let mut grad = Vector3::new(dx, dy, dz);
        let n = out.norm();
        if n > 0.0 {
            // Past the grid the field falls off with the distance to it.
            for k in 0..3 {
                if out[k] != 0.0 {
                    grad[k] = 0.0;
                }
            }
            grad -= out / n;
            return (v - n, grad);
        }
        (v, grad)
    }

    /// Interpolated value at `p`.
    pub fn value(&self, p: &Vector3<f64>) -> f64 {
        self.value_grad(p).0
    }

    /// Values at many points (in parallel when there are many).
    pub fn values_at(&self, points: &[Vector3<f64>], out: &mut [f64]) {
        if points.len() >= 4096 {
            out.par_iter_mut().zip(points.par_iter()).for_each(|(o, p)| *o = self.value(p));
        } else {
            for (o, p) in out.iter_mut().zip(points) {
                *o = self.value(p);
            }
        }
    }

    /// Values and gradients at many points (in parallel when there are many).
    pub fn value_grads_at(&self, points: &[Vector3<f64>], out: &mut [(f64, Vector3<f64>)]) {
        if points.len() >= 4096 {
            out.par_iter_mut().zip(points.par_iter()).for_each(|(o, p)| *o = self.value_grad(p));
        } else {
            for (o, p) in out.iter_mut().zip(points) {
                *o = self.value_grad(p);
            }
        }
    }

    /// The coarse check of the paper: the index of the first frame whose center is closer than
    /// `radius` to a surface according to the field.
    pub fn coarse_check(&self, frames: &[Vector3<f64>], radius: f64) -> Option<usize> {
        frames.iter().position(|p| self.value(p) < radius)
    }

    /// Writes the field (and its cache key) to a file, atomically.
    pub fn save(&self, path: &Path, key: &[u8; 32]) -> std::io::Result<()> {
        let mut buf = Vec::with_capacity(8 + 32 + 8 * 4 + 24 + self.values.len() * 4);
        buf.extend_from_slice(CACHE_MAGIC);
        buf.extend_from_slice(key);
        for d in self.dims {
            buf.extend_from_slice(&(d as u64).to_le_bytes());
        }
        buf.extend_from_slice(&self.resolution.to_le_bytes());
        for k in 0..3 {
            buf.extend_from_slice(&self.origin[k].to_le_bytes());
        }
        for v in &self.values {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        crate::io::write_atomic(path, &buf, true).map_err(std::io::Error::other)
    }

    /// Reads a field written by [`save`](Self::save) if its key matches; `None` for a missing,
    /// stale or corrupt file.
    pub fn load(path: &Path, key: &[u8; 32]) -> Option<SdfGrid> {
        let mut f = std::fs::File::open(path).ok()?;
        let mut head = [0u8; 8 + 32 + 24 + 8 + 24];
        f.read_exact(&mut head).ok()?;
        if &head[..8] != CACHE_MAGIC || &head[8..40] != key {
            return None;
        }
        let u = |o: usize| u64::from_le_bytes(head[o..o + 8].try_into().unwrap_or([0; 8])) as usize;
        let fl = |o: usize| f64::from_le_bytes(head[o..o + 8].try_into().unwrap_or([0; 8]));
        let dims = [u(40), u(48), u(56)];
        let n = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d))?;
        let mut raw = Vec::new();
        f.read_to_end(&mut raw).ok()?;
        if n.checked_mul(4) != Some(raw.len()) {
            return None;
        }
        let values: Vec<f32> = raw.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        let (origin, resolution) = (Vector3::new(fl(72), fl(80), fl(88)), fl(64));
        // What `build` always makes: at least two nodes per axis (one cell to interpolate in), a
        // finite spacing and corner, finite values (a foreign file with the right key is still
        // refused).
        let sane = dims.iter().all(|&d| d >= 2)
            && resolution.is_finite()
            && resolution > 0.0
            && origin.iter().all(|x| x.is_finite())
            && (0..3).all(|k| (origin[k] + dims[k] as f64 * resolution).is_finite())
            && values.iter().all(|v| v.is_finite());
        sane.then_some(SdfGrid { origin, resolution, dims, values })
    }
}

/// The cache key of a field: the scene file's bytes, every mesh file it names, the resolution,
/// the padding and the builder version.
pub fn cache_key(scene_text: &[u8], meshes: &[Vec<u8>], resolution: f64, padding: f64) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(CACHE_MAGIC);
    h.update(env!("CARGO_PKG_VERSION").as_bytes());
    h.update(scene_text);
    for m in meshes {
        h.update((m.len() as u64).to_le_bytes());
        h.update(m);
    }
    h.update(resolution.to_le_bytes());
    h.update(padding.to_le_bytes());
    h.finalize().into()
}

impl crate::base::DistanceField for SdfGrid {
    fn value_grad(&self, p: &Vector3<f64>) -> (f64, Vector3<f64>) {
        SdfGrid::value_grad(self, p)
    }
}

/// The folder of cached fields: `sdf` in [`crate::io::user_dir`]'s cache folder
/// (`~/.cache/aerodm/sdf` on Linux), else `.cache/aerodm/sdf` here.
pub fn cache_dir() -> PathBuf {
    crate::io::user_dir(crate::io::UserDir::Cache).unwrap_or_else(|| PathBuf::from(".cache/aerodm")).join("sdf")
}

/// Loads a scene's field from the cache or builds and caches it. Returns the field and whether
/// it came from the cache.
pub fn load_or_build(
    scene_path: &Path,
    world: &World,
    resolution: f64,
    padding: f64,
) -> Result<(SdfGrid, bool), SdfError> {
    let text = std::fs::read(scene_path).unwrap_or_default();
    let base = super::scene::Scene::base_dir(scene_path);
    let meshes: Vec<Vec<u8>> = world
        .scene
        .obstacles
        .iter()
        .filter_map(|o| match &o.shape {
            super::scene::Shape::Mesh { path, .. } => std::fs::read(base.join(path)).ok(),
            _ => None,
        })
        .collect();
    let key = cache_key(&text, &meshes, resolution, padding);
    let hex: String = key.iter().take(16).map(|b| format!("{b:02x}")).collect();
    let file = cache_dir().join(format!("{hex}.sdf"));
    if let Some(g) = SdfGrid::load(&file, &key) {
        return Ok((g, true));
    }
    // The file's name is its key: one there that does not load is torn or foreign.
    if file.exists() {
        eprintln!("note: {}", crate::io::set_aside(&file, "a truncated or foreign distance-field cache"));
    }
    let g = SdfGrid::build(world, resolution, padding)?;
    // A cache that cannot be written only costs time next run.
    let _ = g.save(&file, &key);
    Ok((g, false))
}
