//! The one map between the project's z-up world and the y-up convention of glTF and Bevy.
//!
//! World `(x, y, z)` (z up, right-handed) is y-up `(x, z, −y)` (right-handed): a rotation of −90°
//! about x, so handedness, lengths and angles are kept.

use nalgebra::Vector3;

/// A z-up world point or direction in y-up coordinates.
pub fn z_up_to_y_up(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, v.z, -v.y)
}

/// A y-up point or direction in z-up world coordinates.
pub fn y_up_to_z_up(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.x, -v.z, v.y)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn inverse_of_each_other_up_is_up_and_right_handed() {
        let v = Vector3::new(1.5, -2.0, 3.25);
        assert_eq!(y_up_to_z_up(&z_up_to_y_up(&v)), v);
        assert_eq!(z_up_to_y_up(&Vector3::z()), Vector3::y());
        let (x, y) = (z_up_to_y_up(&Vector3::x()), z_up_to_y_up(&Vector3::y()));
        assert_eq!(x.cross(&y), z_up_to_y_up(&Vector3::z()));
    }
}
