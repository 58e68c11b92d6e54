//! Where the document's z-up world meets Bevy's y-up render world: the axes map of
//! [`crate::base::axes`] in Bevy's `f32` types.

use bevy::math::{Mat3, Quat, Vec3};
use nalgebra::{Matrix3, Vector3};

use crate::base::axes::{y_up_to_z_up, z_up_to_y_up};

/// A world point or direction in Bevy coordinates.
pub fn to_bevy(v: &Vector3<f64>) -> Vec3 {
    let y = z_up_to_y_up(v);
    Vec3::new(y.x as f32, y.y as f32, y.z as f32)
}

/// A Bevy point or direction in world coordinates.
pub fn from_bevy(v: Vec3) -> Vector3<f64> {
    y_up_to_z_up(&Vector3::new(v.x as f64, v.y as f64, v.z as f64))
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
