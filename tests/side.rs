//! The sides of a mirrored maneuver (`dataset::side`): mirror images of real primitives, and
//! the canonicalization a one-sided model is trained on.

use aerodm::dataset::side::{Side, bank_side, canonicalize, plane_normal};
use aerodm::dataset::{FRAME_DIM, Frame, frame_body_z, frame_pos, frame_rot};
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;
use nalgebra::{Matrix3, Vector3};

/// Every primitive of the committed dataset sample.
fn sample() -> aerodm::dataset::store::Records {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/dataset_sample");
    aerodm::dataset::stats::Dataset::open(&dir).unwrap().records
}

const WALL_RIDE: u32 = 4;

fn mirror_matrix(n: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::identity() - 2.0 * n * n.transpose()
}

/// The 6-D rotation read back without Gram–Schmidt: the stored columns themselves.
fn raw_columns(f: &Frame) -> (Vector3<f64>, Vector3<f64>) {
    let c = |k: usize| Vector3::new(f[k] as f64, f[k + 1] as f64, f[k + 2] as f64);
    (c(4), c(7))
}

#[test]
fn a_mirrored_primitive_is_the_same_flight_in_a_mirror() {
    let r = sample();
    let classifier = Classifier::new(&Library::builtin().unwrap());
    let planes = [Vector3::new(0.0, 1.0, 0.0), Vector3::new(0.6, -0.8, 0.0)];
    let mut checked = 0;
    for i in 0..r.len() {
        let p = r.get(i);
        for n in &planes {
            let m = mirror_matrix(n);
            let q = p.mirrored(n);
            for (a, b) in p
                .history
                .iter()
                .chain(&p.frames)
                .zip(q.history.iter().chain(&q.frames))
            {
                assert_eq!(a[0], b[0], "the flag is kept");
                assert!(
                    (m * frame_pos(a) - frame_pos(b)).norm() < 1e-4,
                    "positions mirrored"
                );
                // Thrust axis and heading mirrored; the attitude stays a rotation.
                assert!((m * frame_body_z(a) - frame_body_z(b)).norm() < 1e-4);
                assert!((m * frame_rot(a).column(0) - frame_rot(b).column(0)).norm() < 1e-4);
                let (x, y) = raw_columns(b);
                assert!(
                    (x.norm() - 1.0).abs() < 1e-4
                        && (y.norm() - 1.0).abs() < 1e-4
                        && x.dot(&y).abs() < 1e-4,
                    "orthonormal columns"
                );
                assert!((frame_rot(b).determinant() - 1.0).abs() < 1e-6);
            }
            let t = |v: [f32; 3]| Vector3::new(v[0] as f64, v[1] as f64, v[2] as f64);
            assert!((m * t(p.target) - t(q.target)).norm() < 1e-4);
            // The mirror image of the mirror image is the primitive.
            let back = q.mirrored(n);
            for (a, b) in p.frames.iter().zip(&back.frames) {
                assert!((0..FRAME_DIM).all(|j| (a[j] - b[j]).abs() < 1e-5));
            }
            // The classifier, which knows nothing of mirrors, sees the same maneuver.
            let (fp, fq) = (
                classifier.features(&p.flown_frames()),
                classifier.features(&q.flown_frames()),
            );
            assert_eq!(classifier.name(&fp), classifier.name(&fq), "primitive {i}");
            assert_eq!(
                (fp.core, fp.apex, fp.bank_hold_s),
                (fq.core, fq.apex, fq.bank_hold_s),
                "primitive {i}"
            );
            assert!(
                (fp.min_up - fq.min_up).abs() < 1e-5
                    && (fp.roll_share - fq.roll_share).abs() < 1e-4,
                "primitive {i}"
            );
            assert!(
                (fp.heading_change_deg.unwrap_or(0.0) - fq.heading_change_deg.unwrap_or(0.0)).abs()
                    < 1e-3,
                "primitive {i}"
            );
        }
        checked += 1;
    }
    assert!(checked >= 100, "{checked} primitives");
}

#[test]
fn the_mirror_plane_keeps_the_target_and_falls_back_to_the_history() {
    let r = sample();
    let p = r.get(0);
    let n = plane_normal(Some([3.0, 4.0, 1.0]), &p.history).unwrap();
    assert!(
        (n - Vector3::new(-0.8, 0.6, 0.0)).norm() < 1e-12,
        "left of the target, horizontal"
    );
    let t = aerodm::dataset::mirror_point([3.0, 4.0, 1.0], &n);
    assert!((t[0] - 3.0).abs() < 1e-6 && (t[1] - 4.0).abs() < 1e-6 && (t[2] - 1.0).abs() < 1e-6);
    // A target straight above gives no direction: the history's last velocity does.
    let mut h = aerodm::diffusion::sampler::hover_history();
    assert_eq!(
        plane_normal(Some([0.0, 0.1, 2.0]), &h),
        None,
        "hovering, target above"
    );
    assert_eq!(plane_normal(None, &h), None);
    h[3][1] = -0.2; // moving +x at 2 m/s into the start
    let n = plane_normal(Some([0.0, 0.1, 2.0]), &h).unwrap();
    assert!((n - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
}

#[test]
fn canonicalizing_puts_every_wall_ride_on_one_side_and_nothing_else_moves() {
    let original = sample();
    let mut r = original.clone();
    let n_mirrored = canonicalize(&mut r, &[WALL_RIDE]);
    let classifier = Classifier::new(&Library::builtin().unwrap());
    let (mut walls, mut sided) = (0, 0);
    let mut changed = 0;
    for i in 0..r.len() {
        let (p, q) = (original.get(i), r.get(i));
        if p.action != WALL_RIDE {
            assert_eq!(p, q, "primitive {i} is no wall ride");
            continue;
        }
        walls += 1;
        changed += usize::from(p != q);
        assert_eq!(p.target, q.target, "the mirror plane holds the target");
        assert_eq!(
            classifier.classify_primitive(&p),
            classifier.classify_primitive(&q)
        );
        // The side, from first principles: the deepest tilt's thrust axis against the
        // target's left.
        let left = Vector3::new(-(p.target[1] as f64), p.target[0] as f64, 0.0);
        let deepest = |f: &[Frame]| {
            f.iter()
                .map(frame_body_z)
                .min_by(|a, b| a.z.total_cmp(&b.z))
                .unwrap()
        };
        let (zp, zq) = (deepest(p.real_frames()), deepest(q.real_frames()));
        if zp.z < 20f64.to_radians().cos() && left.norm() > 0.3 {
            sided += 1;
            assert!(
                zq.dot(&left) >= 0.0,
                "wall ride {i} banks left after canonicalization"
            );
            assert_eq!(
                p != q,
                zp.dot(&left) < 0.0,
                "wall ride {i} is mirrored exactly when it banked right"
            );
            let n = plane_normal(Some(p.target), &p.history).unwrap();
            assert_eq!(bank_side(q.real_frames(), &n), Some(Side::Left));
        }
    }
    assert_eq!(changed, n_mirrored);
    assert!(
        walls >= 20 && sided * 10 >= walls * 8,
        "{sided} of {walls} wall rides bank"
    );
    // The data flies both sides about equally often.
    assert!(
        n_mirrored * 4 >= sided && n_mirrored * 4 <= 3 * sided,
        "{n_mirrored} of {sided} mirrored"
    );
}
