//! The paper's "predefined maneuver design rules": how one expert demonstration is laid out.
//! In the design frame the primitive starts at the origin travelling about `+x`; the
//! trajectory is
//!
//! `pre → start → key₀ … keyₙ → target → post`
//!
//! - `pre` lies 2.5–5 m behind the start, at a heading within ±45° of `+x` (so the four
//!   z-rotations of the augmentation cover every heading), and the trajectory begins there at
//!   the maneuver's approach speed: the history the model conditions on;
//! - the maneuver is entered 1–2.5 m after the start, turned by up to ±30° from `+x`, with
//!   its keys from its file (sampled geometry, optionally mirrored, jittered);
//! - the *grid point* `g` places the target relative to the maneuver's exit, in the frame of
//!   the exit heading: `target = exit + R(ψ_exit) (g + (1 m, 0, 0))`, so every grid point is
//!   reached by flying on from the maneuver (never by turning back through it); the target is
//!   kept within 0.3 m;
//! - `post` (2–4 m on, within ±45° of the way the drone reaches the target, ending at
//!   0.5–4 m/s) continues the flight, so primitives may end anywhere after the maneuver and
//!   the next primitive's history is real flight.
//!
//! Every random number is drawn in a fixed order from the caller's generator, and the flight
//! is optimized in the design frame and only then placed in the world, so a design placed
//! with a start turned by 90° about z is the same flight turned (the round trip the
//! augmentation relies on).

use nalgebra::{Rotation3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Maneuver, ParamValues};
use crate::base::BoundaryState;
use crate::optim::{Problem, Waypoint};

/// The rules shared by every maneuver (the per-maneuver ones are in its file).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DesignRules {
    /// Heading (deg) of the approach at the start is uniform in ±this about `+x`.
    pub history_heading_deg: f64,
    /// Distance (m) of the first waypoint behind the start.
    pub pre_length: [f64; 2],
    /// Slope of the approach and of the continuation (rise per metre), uniform in ±this.
    pub pre_slope: f64,
    /// Distance (m) from the start to the maneuver's entry.
    pub lead: [f64; 2],
    /// Heading (deg) of the maneuver is uniform in ±this about `+x`.
    pub maneuver_turn_deg: f64,
    /// The target lies this far (m) beyond the grid point along the exit heading, so grid
    /// point (0, 0, 0) is not the exit key itself.
    pub exit_gap: f64,
    /// Distance (m) of the last waypoint after the target.
    pub post_length: [f64; 2],
    /// Heading (deg) of the continuation after the target, uniform in ±this about the way
    /// the drone reaches the target.
    pub post_turn_deg: f64,
    /// Speed (m/s) at the end of the continuation.
    pub end_speed: [f64; 2],
    /// Tolerance radius (m) of the start and the target waypoints.
    pub anchor_radius: f64,
    /// If set, the flight must stay within this many metres above the highest waypoint and
    /// below the lowest (a box, unbounded horizontally): keeps the optimizer from diving for
    /// speed and looping tall.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vertical_room: Option<f64>,
}

impl Default for DesignRules {
    fn default() -> Self {
        DesignRules {
            history_heading_deg: 45.0,
            pre_length: [2.5, 5.0],
            pre_slope: 0.1,
            lead: [1.0, 2.5],
            maneuver_turn_deg: 30.0,
            exit_gap: 1.0,
            post_length: [2.0, 4.0],
            post_turn_deg: 45.0,
            end_speed: [0.5, 4.0],
            anchor_radius: 0.3,
            vertical_room: None,
        }
    }
}

/// One laid-out demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct Design {
    /// The problem for the optimizer, in the design frame (start at [`DESIGN_ORIGIN`],
    /// heading `+x`). It is optimized there and the flight is then placed in the world by
    /// `place`: the optimizer is a nonconvex search whose branch decisions depend on
    /// round-off, so optimizing each placement separately would not give the same flight
    /// turned; placing the optimized flight does, exactly.
    pub problem: Problem,
    /// Where the flight goes in the world.
    pub place: Placement3,
    /// Waypoint index of the primitive's start.
    pub start_index: usize,
    /// Waypoint indices of the maneuver's first and last keys.
    pub keys: (usize, usize),
    /// Waypoint index of the target.
    pub target_index: usize,
    /// The sampled geometry.
    pub params: ParamValues,
    /// Whether the mirror image was used.
    pub mirrored: bool,
}

fn uniform(rng: &mut ChaCha8Rng, r: [f64; 2]) -> f64 {
    if r[1] > r[0] { rng.random_range(r[0]..r[1]) } else { r[0] }
}

fn sym(rng: &mut ChaCha8Rng, half: f64) -> f64 {
    if half > 0.0 { rng.random_range(-half..half) } else { 0.0 }
}

fn jitter3(rng: &mut ChaCha8Rng, half: f64) -> Vector3<f64> {
    Vector3::new(sym(rng, half), sym(rng, half), sym(rng, half))
}

fn heading_dir(psi: f64, slope: f64) -> Vector3<f64> {
    Vector3::new(psi.cos(), psi.sin(), slope)
}

/// Where a design is put in the world: the primitive's start position and the heading of
/// the design frame's `+x`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement3 {
    /// World position of the primitive's start.
    pub origin: Vector3<f64>,
    /// World heading (rad) of the design frame's `+x`.
    pub heading: f64,
}

/// Where the design frame's origin is in the optimizer's coordinates (open space: only the
/// height matters, for readability of the problem files).
pub const DESIGN_ORIGIN: [f64; 3] = [0.0, 0.0, 10.0];

impl Default for Placement3 {
    fn default() -> Self {
        Placement3 { origin: Vector3::from(DESIGN_ORIGIN), heading: 0.0 }
    }
}

impl Placement3 {
    /// Places a flight optimized in the design frame.
    pub fn place(&self, traj: &crate::minco::Trajectory) -> crate::minco::Trajectory {
        let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), self.heading);
        traj.placed(self.heading, &(self.origin - rot * Vector3::from(DESIGN_ORIGIN)))
    }
}

/// The approach: the first waypoint and the start velocity, drawn before anything else.
fn approach(rng: &mut ChaCha8Rng, rules: &DesignRules, speed: [f64; 2]) -> (Vector3<f64>, Vector3<f64>) {
    let psi = sym(rng, rules.history_heading_deg.to_radians());
    let len = uniform(rng, rules.pre_length);
    let slope = sym(rng, rules.pre_slope);
    let dir = heading_dir(psi, slope).normalize();
    let v = uniform(rng, speed);
    (-dir * len, dir * v)
}

/// The continuation after the target.
fn continuation(
    rng: &mut ChaCha8Rng,
    rules: &DesignRules,
    target: Vector3<f64>,
    exit_heading: f64,
) -> (Vector3<f64>, Vector3<f64>) {
    let psi = exit_heading + sym(rng, rules.post_turn_deg.to_radians());
    let len = uniform(rng, rules.post_length);
    let slope = sym(rng, rules.pre_slope);
    let dir = heading_dir(psi, slope).normalize();
    let v = uniform(rng, rules.end_speed);
    (target + dir * len, dir * v)
}

fn anchor(pos: Vector3<f64>, radius: f64) -> Waypoint {
    Waypoint { pos: pos.into(), body_z: None, time: None, radius: Some(radius), yaw: None }
}

fn assemble(
    waypoints: Vec<Waypoint>,
    start_vel: Vector3<f64>,
    end_vel: Vector3<f64>,
    description: String,
    room: Option<f64>,
) -> Problem {
    let origin = Vector3::from(DESIGN_ORIGIN);
    let bounds = room.map(|m| {
        let (lo, hi) = waypoints
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), w| (lo.min(w.pos[2]), hi.max(w.pos[2])));
        crate::base::Aabb { min: [-1e3, -1e3, origin.z + lo - m], max: [1e3, 1e3, origin.z + hi + m] }
    });
    let waypoints = waypoints
        .into_iter()
        .map(|mut w| {
            w.pos = (origin + Vector3::from(w.pos)).into();
            w
        })
        .collect();
    problem(waypoints, start_vel, end_vel, description, bounds)
}

/// A problem through `waypoints` with start and end velocities, default vehicle and settings.
fn problem(
    waypoints: Vec<Waypoint>,
    start_vel: Vector3<f64>,
    end_vel: Vector3<f64>,
    description: String,
    bounds: Option<crate::base::Aabb>,
) -> Problem {
    Problem {
        soft_start: None,
        soft_end: None,
        description: Some(description),
        vehicle: Default::default(),
        start: BoundaryState { vel: start_vel.into(), ..Default::default() },
        end: BoundaryState { vel: end_vel.into(), ..Default::default() },
        waypoints,
        polytopes: Vec::new(),
        bounds,
        yaw: None,
        settings: Default::default(),
    }
}

/// A vector of a maneuver's local frame in its mirror image (local y → −y) if `mirrored`.
fn mirror_y(v: Vector3<f64>, mirrored: bool) -> Vector3<f64> {
    if mirrored { Vector3::new(v.x, -v.y, v.z) } else { v }
}

/// Lays out one demonstration of `m` whose target is grid point `g` past the maneuver's
/// exit (see the module docs), placed in the world by `place`.
pub fn design(m: &Maneuver, g: Vector3<f64>, rules: &DesignRules, place: &Placement3, rng: &mut ChaCha8Rng) -> Design {
    let (pre, start_vel) = approach(rng, rules, m.approach_speed);
    let params: ParamValues = m.params.iter().map(|(k, r)| (k.clone(), uniform(rng, *r))).collect();
    let mirrored = m.mirror && rng.random_bool(0.5);
    let flip = |v: Vector3<f64>| mirror_y(v, mirrored);
    let psi = sym(rng, rules.maneuver_turn_deg.to_radians()) + sym(rng, m.jitter.heading_deg.to_radians());
    let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), psi);
    let lead = uniform(rng, rules.lead);
    let height = m.entry_height(&params) + sym(rng, m.jitter.height);
    let entry = rot * Vector3::new(lead, 0.0, 0.0) + Vector3::new(0.0, 0.0, height);
    let local = m.key_positions(&params);
    let radii = m.key_radii(&params);
    let mut waypoints = vec![anchor(pre, rules.anchor_radius), anchor(Vector3::zeros(), rules.anchor_radius)];
    for ((key, p), radius) in m.keys.iter().zip(&local).zip(&radii) {
        let pos = entry + rot * flip(*p) + jitter3(rng, m.jitter.position);
        let body_z = key.body_z.map(|z| {
            let z = rot * flip(Vector3::from(z)).normalize() + jitter3(rng, m.jitter.body_z);
            z.normalize().into()
        });
        waypoints.push(Waypoint { pos: pos.into(), body_z, time: None, radius: *radius, yaw: None });
    }
    let last_key = waypoints.len() - 1;
    let exit_point = Vector3::from(waypoints[last_key].pos);
    let exit = rot * flip(Vector3::from(m.exit_direction));
    let psi_exit = exit.y.atan2(exit.x);
    let target = exit_point
        + Rotation3::from_axis_angle(&Vector3::z_axis(), psi_exit) * (g + Vector3::new(rules.exit_gap, 0.0, 0.0));
    let arrive = target - exit_point;
    let (post, end_vel) = continuation(rng, rules, target, arrive.y.atan2(arrive.x));
    waypoints.push(anchor(target, rules.anchor_radius));
    waypoints.push(Waypoint { pos: post.into(), body_z: None, time: None, radius: None, yaw: None });
    let description = format!(
        "{} with grid point ({:.1}, {:.1}, {:.1}) m past its exit{}, {}",
        m.title,
        g.x,
        g.y,
        g.z,
        if mirrored { ", mirrored" } else { "" },
        params.iter().map(|(k, v)| format!("{k} = {v:.2} m")).collect::<Vec<_>>().join(", ")
    );
    Design {
        problem: assemble(waypoints, start_vel, end_vel, description, m.vertical_room.or(rules.vertical_room)),
        place: *place,
        start_index: 1,
        keys: (2, last_key),
        target_index: last_key + 1,
        params,
        mirrored,
    }
}

/// How [`between`] lays out a designer's primitive.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Between {
    /// Distance (m) from the primitive's start to the maneuver's entry.
    pub lead: f64,
    /// Speed (m/s) on arriving at the target, along the way from the exit.
    pub end_speed: f64,
    /// Tolerance radius (m) of the target.
    pub target_radius: f64,
    /// Where in each parameter's range the geometry is taken (0 = smallest, 1 = largest).
    pub size: f64,
}

impl Default for Between {
    fn default() -> Self {
        Between { lead: 1.5, end_speed: 3.0, target_radius: 0.2, size: 0.5 }
    }
}

/// A designer's primitive as a problem for the optimizer, in world coordinates: from `start`
/// (flying at `start_vel`) through the keys of `maneuver` to `target`; `None` is a plain
/// transit. The maneuver is turned about the vertical so its exit points at the target (a
/// loop's entry faces the target, an Immelmann's faces away), entered `lead` metres along its
/// entry heading at the start's height, with the geometry at `size` of its ranges (smaller
/// where its keys would leave `bounds`) and no jitter. `bounds` keeps the flight inside the
/// venue. `mirrored`: the maneuver's mirror image (local y → −y), where its file allows one.
#[allow(clippy::too_many_arguments)]
pub fn between(
    maneuver: Option<&Maneuver>,
    start: Vector3<f64>,
    start_vel: Vector3<f64>,
    target: Vector3<f64>,
    layout: &Between,
    bounds: Option<crate::base::Aabb>,
    mirrored: bool,
) -> Problem {
    let to = target - start;
    let mut waypoints = vec![Waypoint { pos: start.into(), body_z: None, time: None, radius: None, yaw: None }];
    let (description, arrive) = match maneuver {
        Some(m) => {
            let rot = Rotation3::from_axis_angle(&Vector3::z_axis(), layout_heading(m, start, target));
            let mirrored = mirrored && m.mirror;
            let flip = |v: Vector3<f64>| mirror_y(v, mirrored);
            // The largest geometry up to `size` whose keys lie inside the bounds (a loop in a
            // 4 m room is smaller than one in a hall).
            let at = |size: f64| -> (ParamValues, Vector3<f64>, Vec<Vector3<f64>>) {
                let params: ParamValues =
                    m.params.iter().map(|(k, r)| (k.clone(), r[0] + (r[1] - r[0]) * size)).collect();
                let entry =
                    start + rot * Vector3::new(layout.lead, 0.0, 0.0) + Vector3::new(0.0, 0.0, m.entry_height(&params));
                let keys = m.key_positions(&params).iter().map(|p| entry + rot * flip(*p)).collect();
                (params, entry, keys)
            };
            let fits = |keys: &[Vector3<f64>]| {
                bounds.is_none_or(|b| keys.iter().all(|k| (0..3).all(|i| k[i] >= b.min[i] && k[i] <= b.max[i])))
            };
            let top = layout.size.clamp(0.0, 1.0);
            let size = (0..=8).map(|s| top * (1.0 - s as f64 / 8.0)).find(|&s| fits(&at(s).2)).unwrap_or(0.0);
            let (params, entry, _) = at(size);
            let local = m.key_positions(&params);
            for ((key, p), radius) in m.keys.iter().zip(&local).zip(m.key_radii(&params)) {
                let body_z = key.body_z.map(|z| (rot * flip(Vector3::from(z)).normalize()).into());
                waypoints.push(Waypoint {
                    pos: (entry + rot * flip(*p)).into(),
                    body_z,
                    time: None,
                    radius,
                    yaw: None,
                });
            }
            let exit = Vector3::from(waypoints.last().map_or(start.into(), |w| w.pos));
            (
                format!(
                    "{}{} from ({:.1}, {:.1}, {:.1}) to ({:.1}, {:.1}, {:.1})",
                    m.title,
                    if mirrored { " (mirrored)" } else { "" },
                    start.x,
                    start.y,
                    start.z,
                    target.x,
                    target.y,
                    target.z
                ),
                target - exit,
            )
        }
        None => (
            format!(
                "transit from ({:.1}, {:.1}, {:.1}) to ({:.1}, {:.1}, {:.1})",
                start.x, start.y, start.z, target.x, target.y, target.z
            ),
            to,
        ),
    };
    waypoints.push(anchor(target, layout.target_radius));
    let end_vel = arrive.try_normalize(1e-9).unwrap_or_else(Vector3::x) * layout.end_speed;
    Problem {
        // The arrival velocity is a wish, not a constraint: the next primitive starts from
        // whatever this one ends with.
        soft_end: Some(crate::optim::problem::SoftEnd { vel: 1.0, acc: 0.1, jerk: 0.01 }),
        ..problem(waypoints, start_vel, end_vel, description, bounds)
    }
}

/// The heading (rad, about the vertical) [`between`] turns a maneuver's local frame to: its
/// exit points from `start` at `target` (a loop's entry faces the target, an Immelmann's
/// faces away).
pub fn layout_heading(m: &Maneuver, start: Vector3<f64>, target: Vector3<f64>) -> f64 {
    let to = target - start;
    let e = Vector3::from(m.exit_direction);
    to.y.atan2(to.x) - e.y.atan2(e.x)
}

/// Whether `frames` fly the mirror image of a maneuver whose local y axis is `local_y` in
/// the world (horizontal, unit; [`layout_heading`] turns `e_y` to it): the side of the first
/// frame whose thrust axis leans more than 30° towards ±`local_y` — every mirrored design
/// first tilts its thrust towards its local +y (the barrel roll's and split-S's roll, the wall
/// ride's bank, the Immelmann's half roll), so `false` is the design, `true` its mirror
/// image. `None` if no frame leans that far sideways.
pub fn flies_mirrored(frames: &[crate::base::Frame], local_y: &Vector3<f64>) -> Option<bool> {
    frames
        .iter()
        .filter(|f| f[0] < 0.5)
        .map(|f| crate::base::frame_body_z(f).dot(local_y))
        .find(|d| d.abs() > 0.5)
        .map(|d| d < 0.0)
}

/// A plain transit (no maneuver) from the design origin to grid point `g` moved 2 m ahead,
/// through one or two random intermediate waypoints: the classifier's negatives.
pub fn design_transit(g: Vector3<f64>, rules: &DesignRules, place: &Placement3, rng: &mut ChaCha8Rng) -> Design {
    let target = g + Vector3::new(2.0, 0.0, 0.0);
    let (pre, start_vel) = approach(rng, rules, [1.0, 6.0]);
    let n = rng.random_range(1..=2);
    let mut waypoints = vec![anchor(pre, rules.anchor_radius), anchor(Vector3::zeros(), rules.anchor_radius)];
    for i in 1..=n {
        let f = i as f64 / (n + 1) as f64;
        let lateral = Vector3::new(sym(rng, 2.5), sym(rng, 2.5), sym(rng, 1.0));
        let ahead = Vector3::new(1.5 * (1.0 - f), 0.0, 0.0);
        waypoints.push(Waypoint {
            pos: (target * f + ahead + lateral).into(),
            body_z: None,
            time: None,
            radius: None,
            yaw: None,
        });
    }
    let last = waypoints.len() - 1;
    let from = Vector3::from(waypoints[last].pos);
    let exit = target - from;
    let (post, end_vel) =
        continuation(rng, rules, target, if exit.xy().norm() > 1e-6 { exit.y.atan2(exit.x) } else { 0.0 });
    waypoints.push(anchor(target, rules.anchor_radius));
    waypoints.push(Waypoint { pos: post.into(), body_z: None, time: None, radius: None, yaw: None });
    let description = format!("transit to target ({:.1}, {:.1}, {:.1}) m", target.x, target.y, target.z);
    Design {
        problem: assemble(waypoints, start_vel, end_vel, description, rules.vertical_room),
        place: *place,
        start_index: 1,
        keys: (1, last + 1),
        target_index: last + 1,
        params: ParamValues::new(),
        mirrored: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::maneuver::Library;
    use rand::SeedableRng;

    #[test]
    fn vertical_room_bounds_enclose_every_waypoint_with_the_room() {
        let lib = Library::builtin().unwrap();
        let rules = DesignRules { vertical_room: Some(1.5), ..Default::default() };
        for m in &lib.maneuvers {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let d = design(m, Vector3::new(2.0, -3.0, 1.0), &rules, &Placement3::default(), &mut rng);
            let b = d.problem.bounds.expect("bounds with a vertical room");
            let (lo, hi) = d
                .problem
                .waypoints
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), w| (lo.min(w.pos[2]), hi.max(w.pos[2])));
            // A maneuver's own room overrides the shared rules'.
            let room = m.vertical_room.unwrap_or(1.5);
            assert!((b.min[2] - (lo - room)).abs() < 1e-9 && (b.max[2] - (hi + room)).abs() < 1e-9, "{}", m.name);
            d.problem.validate().unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let plain =
                design(m, Vector3::new(2.0, -3.0, 1.0), &DesignRules::default(), &Placement3::default(), &mut rng);
            assert_eq!(plain.problem.bounds.is_some(), m.vertical_room.is_some(), "{}", m.name);
        }
    }
}
