//! Venues: the SDF against exact distances, the precise check against a thin wall, free-space
//! connectivity of the generated venues, meshes and the SDF cache.

use std::collections::VecDeque;

use aerodm::world::mesh::{RenderPart, TriangleMesh, load_mesh, write_glb};
use aerodm::world::tessellate::tessellate;
use aerodm::world::venues::{VENUES, generate, render_parts};
use aerodm::world::{Obstacle, Scene, SdfGrid, Shape, World};
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const RES: f64 = 0.1;

fn world_of(scene: Scene) -> World {
    World::new(scene, std::path::Path::new("."), "test").expect("valid scene")
}

#[test]
fn sdf_matches_exact_distance_in_every_venue() {
    for venue in VENUES {
        let world = world_of(generate(venue, 1).unwrap());
        let grid = SdfGrid::build(&world, RES, 0.5).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let (lo, hi) = (world.scene.bounds.lo().add_scalar(-0.4), world.scene.bounds.hi().add_scalar(0.4));
        let (mut worst, mut worst_far, mut sign_errors, mut far) = (0.0_f64, 0.0_f64, 0, 0);
        let n = 12_000;
        for _ in 0..n {
            let p = Vector3::from_fn(|k, _| rng.random_range(lo[k]..hi[k]));
            let exact = world.signed_distance(&p);
            let approx = grid.value(&p);
            let err = (approx - exact).abs();
            worst = worst.max(err);
            if exact.abs() > 2.0 * RES {
                worst_far = worst_far.max(err);
                far += 1;
            }
            if exact.abs() > RES && approx.signum() != exact.signum() {
                sign_errors += 1;
            }
        }
        println!(
            "{venue}: {n} points, worst |error| {worst:.4} m, beyond two cells {worst_far:.4} m ({far} points), sign errors {sign_errors}"
        );
        assert!(worst <= RES, "{venue}: worst error {worst} > {RES}");
        assert!(worst_far <= 0.5 * RES, "{venue}: worst error beyond two cells {worst_far} > {}", 0.5 * RES);
        assert_eq!(sign_errors, 0, "{venue}: wrong sign more than a cell from a surface");
        assert!(far > n / 2, "{venue}: most samples are away from surfaces");
    }
}

#[test]
fn sdf_gradient_is_the_interpolant_derivative() {
    let world = world_of(generate("room", 3).unwrap());
    let grid = SdfGrid::build(&world, RES, 0.5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..2000 {
        let p = Vector3::new(rng.random_range(0.2..11.8), rng.random_range(-2.8..2.8), rng.random_range(0.2..3.8));
        let (_, g) = grid.value_grad(&p);
        let h = 1e-6;
        for k in 0..3 {
            let e = Vector3::ith(k, h);
            let fd = (grid.value(&(p + e)) - grid.value(&(p - e))) / (2.0 * h);
            // Skip the measure-zero cell faces where the interpolant's derivative jumps.
            let cell = (p[k] - grid.origin[k]) / RES;
            if (cell - cell.round()).abs() < 1e-4 {
                continue;
            }
            assert!((fd - g[k]).abs() < 1e-5 * (1.0 + g[k].abs()), "axis {k} at {p:?}: fd {fd} vs {}", g[k]);
        }
    }
}

fn thin_wall_scene() -> Scene {
    let mut s = generate("room", 1).unwrap();
    s.obstacles = vec![Obstacle {
        name: Some("thin wall".into()),
        shape: Shape::Box { center: [6.0, 0.0, 2.0], half_extents: [0.01, 2.5, 2.0], yaw: 0.0 },
    }];
    s
}

#[test]
fn precise_check_catches_a_segment_through_a_thin_wall_the_coarse_check_misses() {
    let world = world_of(thin_wall_scene());
    let grid = SdfGrid::build(&world, RES, 0.5).unwrap();
    let r = world.scene.drone_radius;
    // Frames 1.2 m apart along x at 0.1 s: free on both sides of a 2 cm wall at x = 6.
    let frames: Vec<(f64, Vector3<f64>)> =
        (0..6).map(|k| (0.1 * k as f64, Vector3::new(3.0 + 1.2 * k as f64, 0.3, 1.5))).collect();
    let positions: Vec<Vector3<f64>> = frames.iter().map(|f| f.1).collect();
    assert!(positions.iter().all(|p| (p.x - 6.0).abs() > 0.5), "no frame is near the wall");
    assert_eq!(grid.coarse_check(&positions, r), None, "the coarse check sees only frames");
    let report = world.check_frames(&frames, r);
    let c = report.collision.expect("the segment crosses the wall");
    assert_eq!(c.kind, "segment");
    assert_eq!(c.obstacle, "thin wall");
    // First contact when the sphere's front touches the wall's near face.
    let x_contact = 6.0 - 0.01 - r;
    assert!((c.point[0] - x_contact).abs() < 1e-6, "{c:?}");
    let t_expected = 0.1 * (x_contact - 3.0) / 1.2;
    assert!((c.t - t_expected).abs() < 1e-6, "{c:?}");
    // Clear of the wall: no collision.
    let frames: Vec<(f64, Vector3<f64>)> =
        (0..3).map(|k| (0.1 * k as f64, Vector3::new(2.0 + 1.2 * k as f64, 0.3, 1.5))).collect();
    assert!(world.check_frames(&frames, r).collision.is_none());
    // A frame inside an obstacle is a frame collision; leaving the bounds hits `bounds`.
    let inside = world.check_frames(&[(0.0, Vector3::new(6.0, 0.0, 1.0))], r).collision.unwrap();
    assert_eq!((inside.kind.as_str(), inside.obstacle.as_str()), ("frame", "thin wall"));
    let out = world
        .check_frames(&[(0.0, Vector3::new(1.0, 0.0, 1.0)), (1.0, Vector3::new(1.0, 0.0, 5.0))], r)
        .collision
        .unwrap();
    assert_eq!(out.obstacle, "bounds");
    assert!((out.point[2] - (4.0 - r)).abs() < 1e-9, "{out:?}");
}

/// Target nodes where the drone fits with a cell to spare (SDF > radius + resolution), and how
/// many of them are reachable from the start through nodes where it fits (SDF > radius) by
/// 6-connected steps. The cell of margin keeps slivers thinner than the grid can resolve out of
/// the count; they are not space a drone flies in.
fn reachable(world: &World, grid: &SdfGrid) -> (usize, usize) {
    let [nx, ny, nz] = grid.dims;
    let idx = |x: usize, y: usize, z: usize| x + nx * (y + ny * z);
    let r = world.scene.drone_radius;
    let free = |i: usize| grid.values[i] as f64 > r;
    let s = Vector3::from(world.scene.start.pos);
    let g = (s - grid.origin) / grid.resolution;
    let start = idx(g.x.round() as usize, g.y.round() as usize, g.z.round() as usize);
    assert!(free(start), "the start is free");
    let mut seen = vec![false; grid.values.len()];
    let mut q = VecDeque::from([start]);
    seen[start] = true;
    while let Some(i) = q.pop_front() {
        let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
        let mut push = |j: usize| {
            if !seen[j] && free(j) {
                seen[j] = true;
                q.push_back(j);
            }
        };
        if x > 0 {
            push(i - 1)
        }
        if x + 1 < nx {
            push(i + 1)
        }
        if y > 0 {
            push(i - nx)
        }
        if y + 1 < ny {
            push(i + nx)
        }
        if z > 0 {
            push(i - nx * ny)
        }
        if z + 1 < nz {
            push(i + nx * ny)
        }
    }
    let (mut target_free, mut target_reached) = (0, 0);
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let p = grid.origin + Vector3::new(x as f64, y as f64, z as f64) * grid.resolution;
                let i = idx(x, y, z);
                if world.scene.target_region.contains(&p) && grid.values[i] as f64 > r + grid.resolution {
                    target_free += 1;
                    target_reached += usize::from(seen[i]);
                }
            }
        }
    }
    (target_free, target_reached)
}

#[test]
fn generated_venues_are_connected_from_start_to_every_free_target() {
    for venue in ["forest", "factory", "workshop", "room"] {
        let world = world_of(generate(venue, 1).unwrap());
        let grid = SdfGrid::build(&world, 0.2, 0.5).unwrap();
        let (free, reached) = reachable(&world, &grid);
        assert!(free > 1000, "{venue}: target region has free space");
        assert_eq!(reached, free, "{venue}: {} free target nodes unreachable from the start", free - reached);
    }
}

#[test]
fn generators_are_deterministic_and_seeded() {
    for venue in VENUES {
        assert_eq!(generate(venue, 7), generate(venue, 7));
        if venue != "room" || generate(venue, 7) != generate(venue, 8) {
            assert_ne!(generate(venue, 7), generate(venue, 8), "{venue}: the seed matters");
        }
    }
    assert!(generate("moon", 1).is_none());
}

#[test]
fn glb_round_trip_gives_a_solid_mesh_with_the_primitive_distance() {
    let dir = tempfile::tempdir().unwrap();
    let sphere = Shape::Sphere { center: [2.0, 1.0, 1.5], radius: 1.0 };
    let parts =
        vec![RenderPart { name: "ball".into(), color: [1.0, 0.0, 0.0, 1.0], mesh: tessellate(&sphere).unwrap() }];
    let path = dir.path().join("ball.glb");
    std::fs::write(&path, write_glb(&parts)).unwrap();
    // The written file is flat-shaded (unshared vertices); loading merges them back to a
    // closed manifold.
    let mesh = load_mesh(&path, None).unwrap();
    assert!(mesh.is_closed_manifold());
    let mut scene = generate("room", 1).unwrap();
    scene.obstacles = vec![Obstacle {
        name: Some("ball mesh".into()),
        shape: Shape::Mesh {
            path: "ball.glb".into(),
            scale: 1.0,
            offset: [0.0; 3],
            z_up: None,
            weld: aerodm::world::scene::DEFAULT_WELD,
            inside: Default::default(),
        },
    }];
    let world = World::new(scene, dir.path(), "test").unwrap();
    assert!(world.warnings.is_empty(), "{:?}", world.warnings);
    // Against the analytic sphere, up to the tessellation's chord error.
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    for _ in 0..500 {
        let p = Vector3::new(rng.random_range(0.5..3.5), rng.random_range(-0.5..2.5), rng.random_range(0.2..2.8));
        let exact = (p - Vector3::new(2.0, 1.0, 1.5)).norm() - 1.0;
        let d = world.body_distance(0, &p);
        assert!((d - exact).abs() < 0.03, "{p:?}: mesh {d} vs sphere {exact}");
    }
}

#[test]
fn open_mesh_is_a_thin_surface_and_obj_loads() {
    let dir = tempfile::tempdir().unwrap();
    let obj = "v 0 -1 0\nv 0 1 0\nv 0 1 2\nv 0 -1 2\nf 1 2 3\nf 1 3 4\n";
    let path = dir.path().join("sheet.obj");
    std::fs::write(&path, obj).unwrap();
    let mut scene = generate("room", 1).unwrap();
    scene.obstacles = vec![Obstacle {
        name: None,
        shape: Shape::Mesh {
            path: "sheet.obj".into(),
            scale: 1.0,
            offset: [5.0, 0.0, 0.5],
            z_up: None,
            weld: aerodm::world::scene::DEFAULT_WELD,
            inside: Default::default(),
        },
    }];
    let world = World::new(scene, dir.path(), "test").unwrap();
    assert_eq!(world.warnings.len(), 1);
    assert!(world.warnings[0].contains("thin surface"), "{:?}", world.warnings);
    // Unsigned: positive on both sides, zero on it.
    let d1 = world.body_distance(0, &Vector3::new(4.7, 0.0, 1.0));
    let d2 = world.body_distance(0, &Vector3::new(5.3, 0.0, 1.0));
    assert!((d1 - 0.3).abs() < 1e-9 && (d2 - 0.3).abs() < 1e-9);
    // A sweep through the sheet is caught.
    let hit = world.sweep(&Vector3::new(4.0, 0.0, 1.0), &Vector3::new(6.0, 0.0, 1.0), 0.25).unwrap();
    assert!((hit.0 - (1.0 - 0.25) / 2.0).abs() < 1e-6, "{hit:?}");
}

/// Two boxes written face by face as an exporter does: every face has its own four corners, each
/// moved by up to 0.1 µm (printed digits, `f32`); with `open`, the second box has no lid.
fn blocks_obj(open: bool) -> String {
    let boxes = [([2.0, 2.0, 0.0], [4.0, 4.0, 3.0]), ([6.0, 1.0, 0.0], [8.0, 3.0, 2.0])];
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut v, mut f) = (String::new(), String::new());
    let mut n = 0;
    for (b, (lo, hi)) in boxes.iter().enumerate() {
        let c = |i: usize, j: usize, k: usize| [[lo[0], hi[0]][i], [lo[1], hi[1]][j], [lo[2], hi[2]][k]];
        // Corners counter-clockwise seen from outside.
        let faces = [
            [c(0, 0, 0), c(0, 1, 0), c(1, 1, 0), c(1, 0, 0)],
            [c(0, 0, 1), c(1, 0, 1), c(1, 1, 1), c(0, 1, 1)],
            [c(0, 0, 0), c(1, 0, 0), c(1, 0, 1), c(0, 0, 1)],
            [c(0, 1, 0), c(0, 1, 1), c(1, 1, 1), c(1, 1, 0)],
            [c(0, 0, 0), c(0, 0, 1), c(0, 1, 1), c(0, 1, 0)],
            [c(1, 0, 0), c(1, 1, 0), c(1, 1, 1), c(1, 0, 1)],
        ];
        for (k, face) in faces.iter().enumerate() {
            if open && b == 1 && k == 1 {
                continue;
            }
            for p in face {
                let q: Vec<f64> = p.iter().map(|x| x + rng.random_range(-1e-7..1e-7)).collect();
                v += &format!("v {:.9} {:.9} {:.9}\n", q[0], q[1], q[2]);
            }
            f += &format!("f {} {} {}\nf {} {} {}\n", n + 1, n + 2, n + 3, n + 1, n + 3, n + 4);
            n += 4;
        }
    }
    v + &f
}

fn blocks_world(dir: &std::path::Path, open: bool, inside: aerodm::world::scene::MeshInside) -> World {
    std::fs::write(dir.join("blocks.obj"), blocks_obj(open)).unwrap();
    let mut scene = generate("room", 1).unwrap();
    scene.obstacles = vec![Obstacle {
        name: Some("blocks".into()),
        shape: Shape::Mesh {
            path: "blocks.obj".into(),
            scale: 1.0,
            offset: [0.0; 3],
            z_up: None,
            weld: aerodm::world::scene::DEFAULT_WELD,
            inside,
        },
    }];
    World::new(scene, dir, "test").unwrap()
}

#[test]
fn blocks_exported_face_by_face_are_welded_into_solids() {
    use aerodm::world::scene::MeshInside;
    let dir = tempfile::tempdir().unwrap();
    let world = blocks_world(dir.path(), false, MeshInside::Auto);
    assert!(world.warnings.is_empty(), "{:?}", world.warnings);
    // Inside each box the distance is negative, down to the depth of the nearest face.
    for (p, depth) in [([3.0, 3.0, 1.5], 1.0), ([7.0, 2.0, 1.0], 1.0), ([3.5, 2.5, 2.8], 0.2)] {
        let d = world.body_distance(0, &Vector3::from(p));
        assert!((d + depth).abs() < 1e-5, "{p:?}: {d}, expected {}", -depth);
    }
    assert!((world.body_distance(0, &Vector3::new(5.0, 3.0, 1.0)) - 1.0).abs() < 1e-5);
}

#[test]
fn an_open_block_is_named_on_loading_and_can_be_filled_by_its_hull() {
    use aerodm::world::scene::MeshInside;
    let dir = tempfile::tempdir().unwrap();
    let inside = Vector3::new(7.0, 2.0, 1.0);
    let auto = blocks_world(dir.path(), true, MeshInside::Auto);
    assert_eq!(auto.warnings.len(), 1, "{:?}", auto.warnings);
    let w = &auto.warnings[0];
    assert!(w.contains("1 of 2 parts") && w.contains("\"inside\": \"hull\"") && w.contains("weld"), "{w}");
    // A thin surface: the point inside the lidless box is 1 m from its walls, not inside.
    assert!(auto.body_distance(0, &inside) > 0.9);
    let hull = blocks_world(dir.path(), true, MeshInside::Hull);
    assert!(hull.warnings.iter().all(|w| w.contains("convex hull")), "{:?}", hull.warnings);
    assert!((hull.body_distance(0, &inside) + 1.0).abs() < 1e-5, "{}", hull.body_distance(0, &inside));
    assert!((hull.body_distance(0, &Vector3::new(3.0, 3.0, 1.5)) + 1.0).abs() < 1e-5);
    // Asked to be a surface, it is one, without a warning.
    let surface = blocks_world(dir.path(), true, MeshInside::Surface);
    assert!(surface.warnings.is_empty() && surface.body_distance(0, &inside) > 0.9);
}

#[test]
fn render_meshes_load_back_as_gltf() {
    let dir = tempfile::tempdir().unwrap();
    for venue in VENUES {
        let scene = generate(venue, 1).unwrap();
        let bytes = write_glb(&render_parts(&scene));
        let path = dir.path().join(format!("{venue}.glb"));
        std::fs::write(&path, &bytes).unwrap();
        // The glTF crate validates the document and buffers.
        let (doc, buffers, _) = gltf::import(&path).unwrap_or_else(|e| panic!("{venue}: {e}"));
        assert_eq!(buffers.len(), 1);
        assert!(doc.materials().count() >= 2);
        let mesh = load_mesh(&path, None).unwrap();
        let tris: usize =
            scene.obstacles.iter().filter_map(|o| tessellate(&o.shape)).map(|m: TriangleMesh| m.triangles.len()).sum();
        assert_eq!(mesh.triangles.len(), tris + 2, "{venue}: every obstacle and the ground");
        // y-up in the file, z-up again after loading: the same lowest and highest points.
        let span = |vs: &mut dyn Iterator<Item = f64>| {
            vs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), z| (a.min(z), b.max(z)))
        };
        let (lo, hi) = span(&mut mesh.vertices.iter().map(|v| v.z));
        let parts = render_parts(&scene);
        let (elo, ehi) = span(&mut parts.iter().flat_map(|p| p.mesh.vertices.iter().map(|v| v.z)));
        assert!((lo - elo).abs() < 1e-5 && (hi - ehi).abs() < 1e-5, "{venue}: z range {lo}..{hi} vs {elo}..{ehi}");
    }
}

#[test]
fn sdf_cache_round_trips_and_is_keyed_by_content() {
    let dir = tempfile::tempdir().unwrap();
    let world = world_of(generate("room", 1).unwrap());
    let grid = SdfGrid::build(&world, 0.2, 0.5).unwrap();
    let key = aerodm::world::sdf::cache_key(b"scene", &[], 0.2, 0.5);
    let path = dir.path().join("x.sdf");
    grid.save(&path, &key).unwrap();
    assert_eq!(SdfGrid::load(&path, &key), Some(grid.clone()));
    let other = aerodm::world::sdf::cache_key(b"scene!", &[], 0.2, 0.5);
    assert_ne!(key, other);
    assert_eq!(SdfGrid::load(&path, &other), None, "a different scene's key misses");
    assert_ne!(key, aerodm::world::sdf::cache_key(b"scene", &[], 0.1, 0.5), "the resolution is part of the key");
    // A truncated file is ignored, not trusted.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 7]).unwrap();
    assert_eq!(SdfGrid::load(&path, &key), None);
}
