//! Quadrotor parameters and kinodynamic limits.

use nalgebra::{Vector3, Vector4};
use serde::{Deserialize, Serialize};

/// How the heading (rotation about the thrust axis) is chosen; the thrust axis itself is fixed
/// by the acceleration.
///
/// The body y-axis is the projection of a *lateral reference* `m` onto the plane orthogonal to
/// the thrust axis `z`: `y_b = normalize(m − (m·z) z)`, `x_b = y_b × z`. This is regular
/// wherever `m` is not parallel to `z`, in particular through inverted flight (`z = −e3`),
/// where the usual tilt ⊗ yaw (Hopf) construction is singular. See [`crate::flight::flatness`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "mode")]
pub enum Heading {
    /// `m = z × v + blend_speed · ℓ(ψ)`, `ℓ(ψ) = (−sin ψ, cos ψ, 0)`: the nose follows the
    /// velocity, as an aerobatic pilot flies, and falls back to the yaw ψ when the drone is slow.
    /// Loops, rolls, split-S, Immelmann turns and wall rides stay regular; it is singular only
    /// where `z × v` cancels `blend_speed · ℓ` across the thrust axis (slower than
    /// `blend_speed` with the velocity's lateral axis opposite the yaw's), a set a generic
    /// trajectory does not meet.
    Velocity {
        /// Speed (m/s) at which the yaw reference weighs as much as the velocity.
        blend_speed: f64,
    },
    /// `m = ℓ(ψ)`: fixed yaw (body x towards ψ when level). Regular through loops flown along
    /// ψ; singular where the thrust axis is horizontal and along `ℓ` (a 90° bank sideways), so
    /// not for rolls or wall rides.
    Yaw,
    /// The nose is carried along with the thrust axis without turning about it (body x
    /// parallel-transported, `ω_z = 0`), and turns towards the [`Heading::Velocity`] frame at
    /// no more than `follow_rate` rad/s (a smooth saturation, `ω* = follow_rate · tanh(sin e /
    /// 0.5) · |v|² / (|v|² + 0.25 m²/s²)` of the heading error `e`, faded out at rest so a
    /// flight from rest to rest has `ω_z ≈ 0` at both ends; the yaw rate approaches `ω*` with
    /// its acceleration held to a fifth of the rotors' drag-torque authority). The heading is then a property of the whole path, not
    /// of the instant: `minco::AttitudeTrack` integrates it from the start. Yaw is a
    /// quadrotor's weakest axis (its torque is rotor drag, κ · thrust, least while inverted), so
    /// a heading that needs almost no yaw rate is what lets an airframe track the attitude
    /// through aerobatics; `|ω_xy| = |ż|` whatever the heading. Regular wherever the thrust
    /// is not zero.
    Transported {
        /// Largest yaw rate (rad/s) spent turning the nose towards the direction of travel; 0
        /// keeps `ω_z ≡ 0`.
        follow_rate: f64,
    },
}

impl Heading {
    /// Blend speed of the velocity frame a [`Heading::Transported`] nose turns towards.
    pub const TRANSPORTED_BLEND_SPEED: f64 = 1.0;

    /// The default for flown trajectories: transported, turning to the travel at ≤ 0.5 rad/s.
    pub const FLOWN: Heading = Heading::Transported { follow_rate: 0.5 };

    /// Whether the heading is integrated along the path (yaw rate bounded by construction).
    pub fn is_transported(&self) -> bool {
        matches!(self, Heading::Transported { .. })
    }
}

impl Default for Heading {
    fn default() -> Self {
        Heading::Velocity { blend_speed: 1.0 }
    }
}

/// A quadrotor and its kinodynamic limits.
///
/// Thrust is *mass-normalized* (collective thrust force divided by mass, m/s²), so the limits
/// do not depend on the mass; the force in newtons is `mass · thrust`.
///
/// Defaults describe a ~1 kg aerobatic quadrotor (5-inch to 7-inch class with a thrust-to-weight
/// ratio of about 3): a top speed of 8 m/s (what the paper's maneuvers reach in a 12 × 6 × 4 m
/// room, and inside what a motion-capture arena or a cluttered venue allows), thrust from
/// 2 m/s² (motors kept spinning above idle so the attitude controller keeps authority while
/// inverted) to 30 m/s² (≈ 3 g; freestyle quads have 5–8, and a loop of about 1 m radius —
/// what fits under a 4 m ceiling, as the paper's flights do — needs about 3 g at its bottom;
/// with 2 g only half of the compact Immelmann turns and barrel rolls were feasible), roll/pitch
/// rates up to 8 rad/s (well inside a racing quad's 15+ rad/s, leaving the controller margin to
/// track), and a yaw rate up to 3 rad/s (yaw torque comes from rotor drag and is the weakest
/// axis; Aerobatic-Planner limits it to π rad/s). The rotor geometry and inertia (a 250 mm X
/// frame, J = diag(4.5, 4.5, 8)·10⁻³ kg m², κ = 0.016 m) and the rotors' range (0 to 10 N
/// each: 40 N together, a thrust-to-weight ratio of about 4, so that at the planning limit of
/// 3 g a quarter is left for attitude control) give the single-rotor thrusts that the
/// feasibility report checks and the exports write.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Quadrotor {
    /// Mass in kg (only used to report thrust in newtons).
    pub mass: f64,
    /// Gravitational acceleration in m/s².
    pub gravity: f64,
    /// Heading construction of the flatness map.
    pub heading: Heading,
    /// Maximum speed |v| in m/s.
    pub v_max: f64,
    /// Minimum mass-normalized collective thrust in m/s².
    pub thrust_min: f64,
    /// Maximum mass-normalized collective thrust in m/s².
    pub thrust_max: f64,
    /// Maximum roll/pitch body rate |(ω_x, ω_y)| in rad/s.
    pub omega_xy_max: f64,
    /// Maximum yaw body rate |ω_z| in rad/s.
    pub omega_z_max: f64,
    /// Distance from the center to each rotor (m), X configuration (rotors at ±45°).
    pub arm_length: f64,
    /// Principal moments of inertia (kg m²) about body x, y, z.
    pub inertia: [f64; 3],
    /// Rotor drag torque per unit thrust (m): yaw torque = κ · thrust, alternating sign.
    pub torque_ratio: f64,
    /// Largest thrust one rotor gives (N); the smallest is 0 (fixed-pitch rotors do not push).
    pub rotor_thrust_max: f64,
}

impl Default for Quadrotor {
    fn default() -> Self {
        Quadrotor {
            mass: 1.0,
            gravity: 9.81,
            heading: Heading::default(),
            v_max: 8.0,
            thrust_min: 2.0,
            thrust_max: 30.0,
            omega_xy_max: 8.0,
            omega_z_max: 3.0,
            arm_length: 0.12,
            inertia: [0.0045, 0.0045, 0.008],
            torque_ratio: 0.016,
            rotor_thrust_max: 10.0,
        }
    }
}

/// A parameter that is out of its valid range.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`{field}`: expected {expected}, got {value}")]
pub struct InvalidParameter {
    /// The field name, as in the JSON file.
    pub field: &'static str,
    /// What was expected.
    pub expected: &'static str,
    /// What was found.
    pub value: f64,
}

impl Quadrotor {
    /// Single-rotor thrusts (N) for collective thrust `f` (N) and body torque `tau` (N m): the
    /// inverse of the X frame's allocation, rotors 1–4 at 45°, 135°, 225°, 315° from body x,
    /// spinning CCW, CW, CCW, CW (`[f, τ_x, τ_y, τ_z] = M u`, `τ = Σ r_i × (0, 0, u_i) + Σ s_i κ
    /// u_i e_z`).
    pub fn rotor_thrusts(&self, f: f64, tau: &Vector3<f64>) -> Vector4<f64> {
        let l = self.arm_length * std::f64::consts::FRAC_1_SQRT_2;
        let (a, b, c) = (f / 4.0, tau.x / (4.0 * l), tau.y / (4.0 * l));
        let d = tau.z / (4.0 * self.torque_ratio);
        Vector4::new(a + b - c + d, a + b + c - d, a - b + c + d, a - b - c - d)
    }

    /// The rotor thrusts (N) that fly mass-normalized collective thrust `thrust` (m/s²) at body
    /// rates `omega` and angular acceleration `alpha` (rad/s, rad/s², body frame): Euler's
    /// equation `τ = J α + ω × J ω`, then [`rotor_thrusts`](Self::rotor_thrusts).
    pub fn rotor_thrusts_for(&self, thrust: f64, omega: &Vector3<f64>, alpha: &Vector3<f64>) -> Vector4<f64> {
        let j = Vector3::from(self.inertia);
        let tau = j.component_mul(alpha) + omega.cross(&j.component_mul(omega));
        self.rotor_thrusts(self.mass * thrust, &tau)
    }

    /// Checks every field; the first invalid one is reported by name.
    pub fn validate(&self) -> Result<(), InvalidParameter> {
        let positive = |field, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(InvalidParameter { field, expected: "a finite number > 0", value })
            }
        };
        positive("mass", self.mass)?;
        positive("gravity", self.gravity)?;
        positive("v_max", self.v_max)?;
        positive("thrust_max", self.thrust_max)?;
        positive("omega_xy_max", self.omega_xy_max)?;
        positive("omega_z_max", self.omega_z_max)?;
        if !(self.thrust_min.is_finite() && self.thrust_min >= 0.0) {
            return Err(InvalidParameter {
                field: "thrust_min",
                expected: "a finite number >= 0",
                value: self.thrust_min,
            });
        }
        if self.thrust_min >= self.thrust_max {
            return Err(InvalidParameter {
                field: "thrust_min",
                expected: "less than thrust_max",
                value: self.thrust_min,
            });
        }
        if self.thrust_min >= self.gravity {
            return Err(InvalidParameter {
                field: "thrust_min",
                expected: "less than gravity (the vehicle must be able to hover)",
                value: self.thrust_min,
            });
        }
        if self.thrust_max <= self.gravity {
            return Err(InvalidParameter {
                field: "thrust_max",
                expected: "greater than gravity (the vehicle must be able to hover)",
                value: self.thrust_max,
            });
        }
        positive("arm_length", self.arm_length)?;
        positive("torque_ratio", self.torque_ratio)?;
        positive("rotor_thrust_max", self.rotor_thrust_max)?;
        if 4.0 * self.rotor_thrust_max < self.mass * self.thrust_max {
            return Err(InvalidParameter {
                field: "rotor_thrust_max",
                expected: "at least mass · thrust_max / 4 (N: the four rotors must give the collective limit)",
                value: self.rotor_thrust_max,
            });
        }
        for (k, j) in self.inertia.iter().enumerate() {
            positive(["inertia[0]", "inertia[1]", "inertia[2]"][k], *j)?;
        }
        match self.heading {
            Heading::Velocity { blend_speed } => positive("heading.blend_speed", blend_speed)?,
            Heading::Transported { follow_rate }
                if !(follow_rate.is_finite() && follow_rate >= 0.0 && follow_rate <= self.omega_z_max) =>
            {
                return Err(InvalidParameter {
                    field: "heading.follow_rate",
                    expected: "a number in [0, omega_z_max] (rad/s)",
                    value: follow_rate,
                });
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotor_thrusts_reproduce_force_and_torques() {
        let q = Quadrotor::default();
        let u = q.rotor_thrusts(12.0, &Vector3::new(0.1, -0.05, 0.02));
        let l = q.arm_length * std::f64::consts::FRAC_1_SQRT_2;
        let pos = [(l, l), (-l, l), (-l, -l), (l, -l)];
        let spin = [1.0, -1.0, 1.0, -1.0];
        let f: f64 = u.iter().sum();
        let tx: f64 = (0..4).map(|i| pos[i].1 * u[i]).sum();
        let ty: f64 = (0..4).map(|i| -pos[i].0 * u[i]).sum();
        let tz: f64 = (0..4).map(|i| spin[i] * q.torque_ratio * u[i]).sum();
        assert!(
            (f - 12.0).abs() < 1e-12
                && (tx - 0.1).abs() < 1e-12
                && (ty + 0.05).abs() < 1e-12
                && (tz - 0.02).abs() < 1e-12
        );
    }

    #[test]
    fn the_rotors_must_give_the_collective_limit() {
        let q = Quadrotor { rotor_thrust_max: 7.0, ..Quadrotor::default() };
        assert_eq!(q.validate().unwrap_err().field, "rotor_thrust_max");
        assert!(Quadrotor::default().validate().is_ok());
    }
}
