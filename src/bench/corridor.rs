//! `aerodm bench corridor`: FIRI against GCOPTER's numbers (random points in a 6 m box), one
//! polytope in each venue, and the corridor of each example maneuver placed in each venue.

use std::path::PathBuf;
use std::time::Instant;

use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::base::{ErrorStats as Spread, stats as spread};
use crate::corridor::{CorridorBuilder, CorridorSettings, FiriSettings, firi};
use crate::world::World;

/// FIRI on random points, as GCOPTER's measurement.
#[derive(Debug, Clone, Serialize)]
pub struct SyntheticTiming {
    /// Obstacle points.
    pub points: usize,
    /// Milliseconds per polytope (4 iterations).
    pub ms: Spread,
    /// Faces per polytope.
    pub faces: Spread,
}

/// One venue.
#[derive(Debug, Clone, Serialize)]
pub struct VenueTiming {
    /// Venue name.
    pub venue: String,
    /// Obstacle samples and the time to make them (s).
    pub samples: usize,
    /// Seconds to sample the venue.
    pub sample_seconds: f64,
    /// Cover distance of the samples (m).
    pub cover: f64,
    /// Milliseconds per polytope around random free segments.
    pub polytope_ms: Spread,
    /// Obstacle samples in a polytope's local box.
    pub local_points: Spread,
    /// Faces per polytope.
    pub faces: Spread,
    /// Per example maneuver placed in the venue: (name, frames, polytopes, milliseconds).
    pub primitives: Vec<(String, usize, usize, f64)>,
}

/// The whole benchmark.
#[derive(Debug, Clone, Serialize)]
pub struct CorridorBench {
    /// Random points in a 6 m box.
    pub synthetic: Vec<SyntheticTiming>,
    /// The venues.
    pub venues: Vec<VenueTiming>,
}

/// Runs the benchmark (one thread: FIRI itself is serial; corridors of different primitives
/// run in parallel in the experiments).
pub fn run(
    scenes: &[PathBuf],
    sources: &[crate::eval::postprocess::Source],
    polytopes: usize,
) -> Result<CorridorBench, crate::world::SceneError> {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut synthetic = Vec::new();
    for n in [1000, 3000, 10_000] {
        let (mut ms, mut faces) = (Vec::new(), Vec::new());
        for _ in 0..30 {
            let a = Vector3::from_fn(|_, _| rng.random_range(-0.3..0.3));
            let b = a + Vector3::from_fn(|_, _| rng.random_range(-0.5..0.5));
            let pts: Vec<Vector3<f64>> = (0..n)
                .map(|_| Vector3::from_fn(|_, _| rng.random_range(-3.0..3.0)))
                .filter(|p: &Vector3<f64>| (p - a).norm() > 0.3 && (p - b).norm() > 0.3)
                .collect();
            let t = Instant::now();
            let (p, _) = firi(
                &Vector3::repeat(-3.0),
                &Vector3::repeat(3.0),
                &pts,
                &a,
                &b,
                &FiriSettings { iterations: 4, inflate: 0.0 },
            )
            .expect("seed inside");
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            faces.push(p.b.len() as f64);
        }
        synthetic.push(SyntheticTiming { points: n, ms: spread(ms), faces: spread(faces) });
    }
    let mut venues = Vec::new();
    for path in scenes {
        let world = World::load(path)?;
        let t = Instant::now();
        let b = CorridorBuilder::new(&world, CorridorSettings::default());
        let sample_seconds = t.elapsed().as_secs_f64();
        let need = b.inflate() + 0.05;
        let (lo, hi) = b.flyable();
        let (mut ms, mut local, mut faces) = (Vec::new(), Vec::new(), Vec::new());
        let mut tries = 0;
        while ms.len() < polytopes && tries < 100 * polytopes {
            tries += 1;
            let a = Vector3::from_fn(|k, _| rng.random_range(lo[k]..hi[k]));
            let c = a + Vector3::from_fn(|_, _| rng.random_range(-0.5..0.5));
            if world.signed_distance(&a) < need
                || world.signed_distance(&c) < need
                || !(0..3).all(|k| c[k] > lo[k] && c[k] < hi[k])
            {
                continue;
            }
            let r = b.settings.range;
            local.push(
                b.cloud
                    .in_box(&(a.inf(&c).add_scalar(-r - b.inflate())), &(a.sup(&c).add_scalar(r + b.inflate())))
                    .len() as f64,
            );
            let t = Instant::now();
            let Ok(p) = b.polytope(&a, &c) else { continue };
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            faces.push(p.b.len() as f64);
        }
        let mut primitives = Vec::new();
        let clearance = world.scene.drone_radius + world.scene.safety_margin;
        for s in sources {
            let Some((pos, _)) = crate::eval::postprocess::place(&world, s, clearance, 3000, &mut rng) else {
                continue;
            };
            let t = Instant::now();
            let Ok(c) = b.along(&pos) else { continue };
            primitives.push((s.maneuver.clone(), pos.len(), c.polytopes.len(), t.elapsed().as_secs_f64() * 1e3));
        }
        venues.push(VenueTiming {
            venue: world.scene.name.clone(),
            samples: b.cloud.points.len(),
            sample_seconds,
            cover: b.cloud.cover,
            polytope_ms: spread(ms),
            local_points: spread(local),
            faces: spread(faces),
            primitives,
        });
    }
    Ok(CorridorBench { synthetic, venues })
}

/// The benchmark as Markdown tables.
pub fn table(r: &CorridorBench) -> String {
    use std::fmt::Write;
    let mut s = String::from(
        "| FIRI, random points in a 6 m box | ms per polytope: median (p90) | faces |\n| ---: | ---: | ---: |\n",
    );
    for x in &r.synthetic {
        let _ = writeln!(s, "| {} | {:.2} ({:.2}) | {:.0} |", x.points, x.ms.median, x.ms.p90, x.faces.median);
    }
    s.push_str("\n| venue | samples (cover) | sampling | ms per polytope: median (p90) | local samples | faces | per primitive: frames → polytopes, ms |\n| --- | ---: | ---: | ---: | ---: | ---: | --- |\n");
    for v in &r.venues {
        let prims: Vec<String> = v.primitives.iter().map(|(n, f, p, ms)| format!("{n} {f}→{p}, {ms:.0}")).collect();
        let _ = writeln!(
            s,
            "| {} | {} ({:.3} m) | {:.2} s | {:.2} ({:.2}) | {:.0} | {:.0} | {} |",
            v.venue,
            v.samples,
            v.cover,
            v.sample_seconds,
            v.polytope_ms.median,
            v.polytope_ms.p90,
            v.local_points.median,
            v.faces.median,
            prims.join("; ")
        );
    }
    s
}
