//! The one place where the document's z-up world meets Bevy's y-up render world.
//!
//! World `(x, y, z)` (z up, right-handed) is Bevy `(x, z, −y)` (y up, right-handed): a rotation
//! of −90° about x, so handedness, lengths and angles are kept.

use bevy::math::{Mat3, Quat, Vec3};
use nalgebra::{Matrix3, Vector3};

/// A world point or direction in Bevy coordinates.
pub fn to_bevy(v: &Vector3<f64>) -> Vec3 {
    Vec3::new(v.x as f32, v.z as f32, -v.y as f32)
}

/// A Bevy point or direction in world coordinates.
pub fn from_bevy(v: Vec3) -> Vector3<f64> {
    Vector3::new(v.x as f64, -v.z as f64, v.y as f64)
}

/// A world attitude (body to world, columns = body axes) as a Bevy rotation.
pub fn rotation_to_bevy(r: &Matrix3<f64>) -> Quat {
    let col = |i: usize| to_bevy(&r.column(i).into_owned());
    Quat::from_mat3(&Mat3::from_cols(col(0), col(1), col(2)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_up_is_up() {
        let v = Vector3::new(1.5, -2.0, 3.25);
        assert!((from_bevy(to_bevy(&v)) - v).norm() < 1e-6);
        assert_eq!(to_bevy(&Vector3::z()), Vec3::Y);
        // Right-handed both sides: x × y = z maps to x' × y' = z'.
        let (x, y) = (to_bevy(&Vector3::x()), to_bevy(&Vector3::y()));
        assert!((x.cross(y) - to_bevy(&Vector3::z())).length() < 1e-6);
    }
}
