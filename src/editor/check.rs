//! The flight check (the "Flight check" switch at the right of the menu bar, View, or C): the
//! current flight's feasibility report whole and per primitive — speed, thrust, body rates, rotor thrust, clearance, key attitudes,
//! each against its limit — and its simulated flight ([`crate::sim::fly_trajectory`] with the
//! default controller, run on its own thread whenever the flight changes), with the tracking
//! error in attitude and position per primitive against the export gate's 10° and 0.10 m. Each
//! violation is a row; clicking one moves the time cursor there and points the camera at it.
//! During playback the simulated drone can fly beside the planned one (a ghost), and a
//! tracking-error plot joins the others under the view.

use std::sync::Mutex;
use std::sync::mpsc::{Receiver, TryRecvError, channel};

use bevy::prelude::*;
use bevy_egui::egui;
use nalgebra::Vector3;

use super::state::{FlownSample, Plans, Playback};
use crate::export::gate::{TRACK_ATTITUDE_DEG, TRACK_POSITION_M};
use crate::plan::{FeasibilityReport, PostResult};
use crate::sim::{SimResult, SimSettings, Tracking};

/// The simulation of the check: the default controller ([`SimSettings::default`], what `aerodm
/// simulate` and the export gate fly), every step recorded.
pub const CHECK_SIM: SimSettings = SimSettings { record_every: 1, ..SimSettings::DEFAULT };

/// Which flight a simulation belongs to: the plans' revision, whether it is the preview flight,
/// and its duration's bits (a new flight of the same revision is a new trajectory).
type FlightKey = (u64, bool, u64);

fn key_of(plans: &Plans) -> Option<FlightKey> {
    plans.post.as_ref().map(|p| (plans.revision, plans.post_preview, p.trajectory.duration().to_bits()))
}

/// The flight check's state.
#[derive(Resource, Default)]
pub struct FlightCheck {
    /// Whether the panel is shown.
    pub open: bool,
    /// Whether the simulated drone flies beside the planned one.
    pub ghost: bool,
    /// The simulated flight of [`Self::key`] (`Err`: it diverged, or the attitude is singular).
    pub sim: Option<Result<SimResult, String>>,
    key: Option<FlightKey>,
    job: Option<(FlightKey, Mutex<Receiver<Option<SimResult>>>)>,
    /// A place the camera should look at (set by a clicked violation, taken by the camera).
    pub focus: Option<Vector3<f64>>,
}

impl FlightCheck {
    /// The simulation of the current flight, if it is done.
    pub fn current(&self, plans: &Plans) -> Option<&SimResult> {
        match (&self.sim, key_of(plans)) {
            (Some(Ok(r)), Some(k)) if self.key == Some(k) => Some(r),
            _ => None,
        }
    }

    /// Starts the simulation of a flight it has not simulated, and takes a finished one.
    pub fn update(&mut self, plans: &Plans) {
        let want = key_of(plans);
        if let Some((k, rx)) = &self.job {
            let answer = match rx.lock() {
                Ok(rx) => rx.try_recv(),
                Err(_) => Err(TryRecvError::Disconnected),
            };
            match answer {
                Ok(r) => {
                    self.key = Some(*k);
                    self.sim = Some(r.ok_or_else(|| {
                        "the simulated flight diverged (or the attitude is singular somewhere)".to_string()
                    }));
                    self.job = None;
                }
                Err(TryRecvError::Empty) => {}
                Err(TryRecvError::Disconnected) => self.job = None,
            }
        }
        let (Some(want), Some(post)) = (want, plans.post.as_ref()) else { return };
        let running = self.job.as_ref().map(|(k, _)| *k);
        if self.key == Some(want) || running == Some(want) {
            return;
        }
        // A newer flight: simulate it (a stale job's answer is dropped with its channel).
        let (quad, traj) = (post.vehicle, post.trajectory.clone());
        let (tx, rx) = channel();
        if std::thread::Builder::new()
            .name("flight check".into())
            .spawn(move || {
                // Every step recorded, so that each primitive's worst error is the simulator's.
                let _ = tx.send(crate::sim::fly_trajectory(&quad, &traj, &CHECK_SIM));
            })
            .is_ok()
        {
            self.job = Some((want, Mutex::new(rx)));
        }
    }
}

/// One line of the limits table: what, the value, the limit, whether it holds.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// What is checked.
    pub what: &'static str,
    /// The flight's figure.
    pub value: String,
    /// The limit it is held to.
    pub limit: String,
    /// Whether it holds.
    pub ok: bool,
}

/// The limits table of a span of the flight (the whole or one primitive): every checked figure
/// against its limit as the report judges it (speed, thrust and rates with the report's
/// tolerance; rotors, clearance, key attitude without), and the simulated tracking against the
/// export gate's.
pub fn rows(
    s: &crate::plan::postprocess::Summary,
    l: &crate::plan::postprocess::Limits,
    track: Option<&Tracking>,
) -> Vec<Row> {
    let tol = 1.0 + l.tolerance;
    let mut rows = vec![
        Row {
            what: "speed",
            value: format!("{:.2} m/s", s.max_speed),
            limit: format!("≤ {:.2}", l.v_max),
            ok: s.max_speed <= l.v_max * tol,
        },
        Row {
            what: "thrust",
            value: format!("{:.1}–{:.1} m/s²", s.thrust[0], s.thrust[1]),
            limit: format!("{:.1}–{:.1}", l.thrust[0], l.thrust[1]),
            ok: s.thrust[0] >= l.thrust[0] * (1.0 - l.tolerance) && s.thrust[1] <= l.thrust[1] * tol,
        },
        Row {
            what: "roll/pitch rate",
            value: format!("{:.2} rad/s", s.max_omega_xy),
            limit: format!("≤ {:.2}", l.omega_xy),
            ok: s.max_omega_xy <= l.omega_xy * tol,
        },
        Row {
            what: "yaw rate",
            value: format!("{:.2} rad/s", s.max_omega_z),
            limit: format!("≤ {:.2}", l.omega_z),
            ok: s.max_omega_z <= l.omega_z * tol,
        },
        Row {
            what: "rotor thrust",
            value: format!("{:.2}–{:.2} N", s.rotor_thrust[0], s.rotor_thrust[1]),
            limit: format!("{:.0}–{:.1}", l.rotor_thrust[0], l.rotor_thrust[1]),
            ok: s.rotor_thrust[0] >= l.rotor_thrust[0] && s.rotor_thrust[1] <= l.rotor_thrust[1],
        },
        Row {
            what: "clearance",
            value: format!("{:.3} m", s.min_clearance),
            limit: format!("≥ {:.3}", l.clearance),
            ok: s.min_clearance >= l.clearance,
        },
        Row {
            what: "key attitude",
            value: format!("{:.1}°", s.max_key_error_deg),
            limit: format!("≤ {:.0}", l.key_attitude_deg),
            ok: s.max_key_error_deg <= l.key_attitude_deg,
        },
    ];
    if let Some(t) = track {
        rows.push(Row {
            what: "tracking attitude",
            value: format!("{:.1}°", t.attitude.0),
            limit: format!("≤ {TRACK_ATTITUDE_DEG:.0}"),
            ok: t.attitude.0 <= TRACK_ATTITUDE_DEG,
        });
        rows.push(Row {
            what: "tracking position",
            value: format!("{:.3} m", t.position.0),
            limit: format!("≤ {TRACK_POSITION_M:.2}"),
            ok: t.position.0 <= TRACK_POSITION_M,
        });
    }
    rows
}

/// A violation: what, its value against its limit, when, in which primitive, where.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// What fails, with its value and limit.
    pub text: String,
    /// When (s).
    pub t: f64,
    /// Which primitive (0-based).
    pub primitive: u32,
    /// Where (m).
    pub point: Vector3<f64>,
}

/// Every violation of the flight: the report's failures and, from the simulated flight, each
/// primitive whose tracking exceeds the gate's, in time order.
pub fn violations(post: &PostResult, sim: Option<&SimResult>) -> Vec<Violation> {
    let r: &FeasibilityReport = &post.report;
    let mut out: Vec<Violation> = r
        .failures
        .iter()
        .map(|f| Violation {
            text: format!("{}: {:.3} against {:.3}", f.constraint, f.value, f.limit),
            t: f.t,
            primitive: f.primitive,
            point: Vector3::from(f.point),
        })
        .collect();
    if let Some(sim) = sim {
        for p in &r.primitives {
            let Some(tr) = sim.tracking_between(p.t[0], p.t[1]) else { continue };
            let prim = p.primitive.unwrap_or(0);
            if tr.attitude.0 > TRACK_ATTITUDE_DEG {
                out.push(Violation {
                    text: format!("simulated attitude error: {:.1}° against {TRACK_ATTITUDE_DEG:.0}°", tr.attitude.0),
                    t: tr.attitude.1,
                    primitive: prim,
                    point: post.trajectory.eval(tr.attitude.1, 0),
                });
            }
            if tr.position.0 > TRACK_POSITION_M {
                out.push(Violation {
                    text: format!("simulated position error: {:.3} m against {TRACK_POSITION_M:.2} m", tr.position.0),
                    t: tr.position.1,
                    primitive: prim,
                    point: post.trajectory.eval(tr.position.1, 0),
                });
            }
        }
    }
    out.sort_by(|a, b| a.t.total_cmp(&b.t));
    out
}

/// When, within `[t0, t1]`, the figure of the row `what` is at its worst (nearest its limit):
/// the flown samples' fastest, hardest-thrusting, fastest-turning or closest moment, or the
/// simulated flight's worst tracking; `None` for the figures without samples of their own
/// (rotor thrust, key attitude).
pub fn worst_at(what: &str, flown: &[FlownSample], t0: f64, t1: f64, track: Option<&Tracking>) -> Option<f64> {
    let span = flown.iter().filter(|s| s.t >= t0 - 1e-9 && s.t <= t1 + 1e-9);
    let arg = |key: &dyn Fn(&FlownSample) -> f64| span.clone().max_by(|a, b| key(a).total_cmp(&key(b))).map(|s| s.t);
    match what {
        "speed" => arg(&|s| s.speed),
        "thrust" => arg(&|s| s.thrust),
        "roll/pitch rate" => arg(&|s| s.omega.xy().norm()),
        "yaw rate" => arg(&|s| s.omega.z.abs()),
        "clearance" => arg(&|s| -s.clearance),
        "tracking attitude" => track.map(|t| t.attitude.1),
        "tracking position" => track.map(|t| t.position.1),
        _ => None,
    }
}

/// The table of `rows`; each figure with a worst moment (`at`) is a link there. Returns the
/// time of the one clicked.
fn table(ui: &mut egui::Ui, id: &str, rows: &[Row], at: &dyn Fn(&str) -> Option<f64>) -> Option<f64> {
    let mut go = None;
    egui::Grid::new(id).num_columns(4).striped(true).show(ui, |ui| {
        for r in rows {
            let (mark, color) = if r.ok {
                ("✔", egui::Color32::from_rgb(120, 220, 120))
            } else {
                ("✖", egui::Color32::from_rgb(255, 110, 100))
            };
            ui.colored_label(color, mark);
            match at(r.what) {
                Some(t) => {
                    if ui.link(r.what).on_hover_text(format!("go to its worst, t = {t:.2} s")).clicked() {
                        go = Some(t);
                    }
                }
                None => {
                    ui.label(r.what);
                }
            }
            ui.label(&r.value);
            ui.label(&r.limit);
            ui.end_row();
        }
    });
    go
}

/// The panel's content.
pub fn panel(ui: &mut egui::Ui, check: &mut FlightCheck, plans: &Plans, playback: &mut Playback) {
    ui.horizontal(|ui| {
        ui.heading("Flight check");
        ui.checkbox(&mut check.ghost, "simulated ghost");
    });
    let Some(post) = plans.post.as_ref() else {
        ui.label("no flight yet: the check follows when planning has made one");
        return;
    };
    let r = &post.report;
    let sim = check.current(plans).cloned();
    let current = plans.revision == check.key.map_or(u64::MAX, |k| k.0);
    let found = violations(post, sim.as_ref());
    if plans.post_preview {
        ui.colored_label(egui::Color32::from_rgb(255, 190, 90), "preview flight: the full-quality one is on its way");
    }
    if found.is_empty() && sim.is_some() {
        ui.colored_label(
            egui::Color32::from_rgb(120, 220, 120),
            "every check passes, and the simulated drone tracks it",
        );
    } else if !found.is_empty() {
        ui.colored_label(
            egui::Color32::from_rgb(255, 110, 100),
            format!("{} violation{}", found.len(), if found.len() == 1 { "" } else { "s" }),
        );
    }
    match (&check.sim, current, sim.is_some()) {
        (_, _, true) => {}
        (Some(Err(e)), true, _) => {
            ui.colored_label(egui::Color32::from_rgb(255, 110, 100), e);
        }
        _ => {
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("simulating the flight…");
            });
        }
    }
    egui::ScrollArea::vertical().show(ui, |ui| {
        if !found.is_empty() {
            ui.label(egui::RichText::new("Violations (click to go there)").strong());
            for v in &found {
                let text = format!("t = {:.2} s, primitive {}: {}", v.t, v.primitive + 1, v.text);
                if ui.selectable_label(false, text).clicked() {
                    playback.t = v.t;
                    playback.playing = false;
                    check.focus = Some(v.point);
                }
            }
            ui.separator();
        }
        let end = post.trajectory.duration();
        let whole_track = sim.as_ref().and_then(|s| s.tracking_between(0.0, end));
        ui.label(egui::RichText::new(format!("Whole flight, {end:.1} s (click a figure to go to its worst)")).strong());
        let mut go = table(ui, "check whole", &rows(&r.whole, &r.limits, whole_track.as_ref()), &|w| {
            worst_at(w, &plans.flown, 0.0, end, whole_track.as_ref())
        });
        for p in &r.primitives {
            let i = p.primitive.unwrap_or(0);
            let track = sim.as_ref().and_then(|s| s.tracking_between(p.t[0], p.t[1]));
            let rs = rows(p, &r.limits, track.as_ref());
            let bad = rs.iter().filter(|r| !r.ok).count();
            let title = format!(
                "Primitive {}: {:.1}–{:.1} s{}",
                i + 1,
                p.t[0],
                p.t[1],
                if bad == 0 { String::new() } else { format!(" — {bad} failing") }
            );
            let at = |w: &str| worst_at(w, &plans.flown, p.t[0], p.t[1], track.as_ref());
            let clicked = egui::CollapsingHeader::new(title)
                .id_salt(("check primitive", i))
                .default_open(bad > 0)
                .show(ui, |ui| table(ui, &format!("check primitive {i}"), &rs, &at));
            go = go.or(clicked.body_returned.flatten());
        }
        if let Some(t) = go {
            playback.t = t;
            playback.playing = false;
            check.focus = Some(post.trajectory.eval(t.clamp(0.0, end), 0));
        }
    });
}

/// Simulates each new flight (its own thread) and takes the answers, while the check or its
/// ghost is shown.
pub fn update_check(mut check: ResMut<FlightCheck>, plans: Res<Plans>) {
    if check.open || check.ghost {
        check.update(&plans);
    }
}

/// The simulated drone at the playback time, beside the planned one: a ring and a line to
/// where the plan has it.
pub fn draw_ghost(check: Res<FlightCheck>, plans: Res<Plans>, playback: Res<Playback>, mut gizmos: Gizmos) {
    if !check.ghost {
        return;
    }
    let (Some(sim), Some(post)) = (check.current(&plans), plans.post.as_ref()) else { return };
    let i = sim.samples.partition_point(|s| s.t < playback.t).min(sim.samples.len().saturating_sub(1));
    let Some(s) = sim.samples.get(i) else { return };
    let flown = super::convert::to_bevy(&Vector3::from(s.pos));
    let planned = super::convert::to_bevy(&post.trajectory.eval(playback.t.clamp(0.0, post.trajectory.duration()), 0));
    let c = Color::srgba(1.0, 0.55, 0.95, 0.9);
    gizmos.sphere(Isometry3d::from_translation(flown), 0.14, c);
    gizmos.line(flown, planned, c.with_alpha(0.6));
}

#[cfg(test)]
mod tests {
    use egui_kittest::Harness;
    use egui_kittest::kittest::Queryable;

    use super::*;
    use crate::plan::postprocess::Failure;

    fn plans_of(post: PostResult) -> Plans {
        Plans {
            post: Some(post),
            revision: 7,
            status: super::super::state::PlanStatus::Done { seconds: 1.0 },
            ..Plans::default()
        }
    }

    fn simulated(check: &mut FlightCheck, plans: &Plans) {
        for _ in 0..2000 {
            check.update(plans);
            if check.current(plans).is_some() {
                return;
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        panic!("no simulation");
    }

    #[test]
    fn the_check_agrees_with_the_report_and_the_simulator() {
        let post = super::super::export::tests::planned().1.clone();
        let plans = plans_of(post.clone());
        let mut check = FlightCheck::default();
        simulated(&mut check, &plans);
        // The simulation is `aerodm simulate`'s: the same controller and settings on the same
        // trajectory and vehicle.
        let direct = crate::sim::fly_trajectory(&post.vehicle, &post.trajectory, &SimSettings::default()).unwrap();
        let mine = check.current(&plans).unwrap();
        assert_eq!((mine.max_att_error_deg, mine.max_pos_error), (direct.max_att_error_deg, direct.max_pos_error));
        assert!(mine.samples.len() > direct.samples.len() * 19, "every step recorded");
        // The rows are the report's figures, judged as the report judges them.
        let r = &post.report;
        let whole = mine.tracking_between(0.0, post.trajectory.duration()).unwrap();
        assert_eq!((whole.attitude.0, whole.position.0), (direct.max_att_error_deg, direct.max_pos_error));
        let rows_whole = rows(&r.whole, &r.limits, Some(&whole));
        assert_eq!(rows_whole[0].value, format!("{:.2} m/s", r.whole.max_speed));
        assert_eq!(rows_whole[5].value, format!("{:.3} m", r.whole.min_clearance));
        assert!(r.passed && rows_whole.iter().all(|x| x.ok), "{rows_whole:?}");
        assert!(violations(&post, Some(&direct)).is_empty());
        // A new flight is simulated anew; the old answer is not shown for it.
        let mut other = plans_of(post.clone());
        other.revision = 8;
        check.update(&other);
        assert!(check.current(&other).is_none());
        simulated(&mut check, &other);
    }

    #[test]
    fn every_failure_is_a_row_and_a_click_goes_there() {
        let mut post = super::super::export::tests::planned().1.clone();
        // A report that failed (as post-processing writes one): a collision and a speed.
        let at = |t: f64| post.trajectory.eval(t, 0);
        let (t1, t2) = (0.5, post.trajectory.duration() * 0.6);
        let (p1, p2) = (at(t1), at(t2));
        post.report.failures = vec![
            Failure { constraint: "speed".into(), value: 9.3, limit: 8.4, t: t2, primitive: 0, point: p2.into() },
            Failure {
                constraint: "collision with wall".into(),
                value: 0.1,
                limit: 0.25,
                t: t1,
                primitive: 0,
                point: p1.into(),
            },
        ];
        post.report.passed = false;
        let found = violations(&post, None);
        assert_eq!(found.iter().map(|v| v.t).collect::<Vec<_>>(), vec![t1, t2], "in time order");
        struct St {
            check: FlightCheck,
            plans: Plans,
            playback: Playback,
        }
        let st = St { check: FlightCheck::default(), plans: plans_of(post), playback: Playback::default() };
        let mut h = Harness::builder()
            .with_size(egui::vec2(500.0, 700.0))
            .build_ui_state(|ui, st: &mut St| panel(ui, &mut st.check, &st.plans, &mut st.playback), st);
        h.run_steps(3);
        h.get_by_label("2 violations");
        h.get_by_label_contains("collision with wall: 0.100 against 0.250").click();
        h.run_steps(2);
        let st = h.state();
        assert_eq!(st.playback.t, t1);
        assert!(!st.playback.playing);
        assert_eq!(st.check.focus, Some(p1));
    }

    /// On a flight that passes, each figure still leads to its worst moment: the time the flown
    /// samples are at the figure the report gives, a click there moves the cursor and the camera.
    #[test]
    fn a_figure_goes_to_its_worst_moment() {
        let (world, post) = super::super::export::tests::planned();
        let mut plans = plans_of(post.clone());
        plans.flown = crate::plan::live::sample_flown(post, world);
        let end = post.trajectory.duration();
        let w = &post.report.whole;
        let flown = plans.flown.clone();
        let at = |what: &str| worst_at(what, &flown, 0.0, end, None).unwrap();
        let sample = |t: f64| flown.iter().find(|s| s.t == t).unwrap();
        // The flown samples (every 10 ms) meet the report's figures (its own sampling) closely.
        assert!((sample(at("speed")).speed - w.max_speed).abs() < 0.01 * w.max_speed, "speed");
        assert!((sample(at("thrust")).thrust - w.thrust[1]).abs() < 0.01 * w.thrust[1], "thrust");
        assert!((sample(at("roll/pitch rate")).omega.xy().norm() - w.max_omega_xy).abs() < 0.02 * w.max_omega_xy);
        assert!((sample(at("clearance")).clearance - w.min_clearance).abs() < 0.005, "clearance");
        assert!(worst_at("rotor thrust", &flown, 0.0, end, None).is_none());
        // Within a primitive's span only.
        let p = &post.report.primitives[0];
        let t = worst_at("speed", &flown, p.t[0], p.t[1], None).unwrap();
        assert!(t >= p.t[0] - 1e-9 && t <= p.t[1] + 1e-9);
        struct St {
            check: FlightCheck,
            plans: Plans,
            playback: Playback,
        }
        let st =
            St { check: FlightCheck::default(), plans, playback: Playback { playing: true, ..Playback::default() } };
        let mut h = Harness::builder()
            .with_size(egui::vec2(500.0, 700.0))
            .build_ui_state(|ui, st: &mut St| panel(ui, &mut st.check, &st.plans, &mut st.playback), st);
        h.run_steps(3);
        h.get_all_by_label("clearance").next().expect("the whole flight's clearance").click();
        h.run_steps(2);
        let t = at("clearance");
        assert_eq!(h.state().playback.t, t);
        assert!(!h.state().playback.playing);
        assert_eq!(h.state().check.focus, Some(post.trajectory.eval(t, 0)));
    }
}
