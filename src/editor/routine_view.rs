//! The routine in 3-D: the start, each target (selected yellow, flagged red, coloured by its
//! maneuver otherwise) with a drop line to the floor, the planned flight coloured by speed or
//! clearance, and the drone flying it at the playback time with its body axes and thrust.

use bevy::prelude::*;
use nalgebra::Vector3;

use super::convert::{rotation_to_bevy, to_bevy};
use super::state::{ColorBy, Doc, Plans, Playback, Selection, ViewOptions};

/// The colour of a maneuver (timeline, markers).
pub fn maneuver_color(name: &str) -> Color {
    match name {
        "power_loop" => Color::srgb(0.30, 0.60, 1.00),
        "barrel_roll" => Color::srgb(0.95, 0.55, 0.20),
        "split_s" => Color::srgb(0.75, 0.40, 0.95),
        "immelmann" => Color::srgb(0.30, 0.85, 0.55),
        "wall_ride" => Color::srgb(0.95, 0.80, 0.25),
        _ => Color::srgb(0.70, 0.72, 0.75),
    }
}

/// Blue → green → yellow → red over `[0, 1]`.
pub fn ramp(x: f64) -> Color {
    let x = x.clamp(0.0, 1.0) as f32;
    let (r, g, b) =
        if x < 0.5 { (0.0, 2.0 * x, 1.0 - 2.0 * x) } else { (2.0 * (x - 0.5), 1.0 - 2.0 * (x - 0.5) * 0.6, 0.0) };
    Color::srgb(0.15 + 0.85 * r, 0.2 + 0.8 * g, 0.15 + 0.85 * b)
}

/// The drone model's root.
#[derive(Component)]
pub struct Drone;

/// Draws the routine and moves the drone.
pub struct RoutineViewPlugin;

impl Plugin for RoutineViewPlugin {
    fn build(&self, app: &mut App) {
        super::drones::gizmo_configs(app);
        app.add_systems(Startup, spawn_drone).add_systems(
            Update,
            (draw_routine, move_drone, super::check::draw_ghost, super::drones::draw_fleet)
                .in_set(super::EditorSet::Draw),
        );
    }
}

fn spawn_drone(
    mut commands: Commands,
    mut meshes: ResMut<Assets<Mesh>>,
    mut materials: ResMut<Assets<StandardMaterial>>,
) {
    let body = materials.add(StandardMaterial { base_color: Color::srgb(0.12, 0.12, 0.13), ..default() });
    let rotor = materials.add(StandardMaterial {
        base_color: Color::srgba(0.85, 0.85, 0.9, 0.6),
        alpha_mode: AlphaMode::Blend,
        ..default()
    });
    let nose = materials.add(StandardMaterial { base_color: Color::srgb(0.9, 0.2, 0.2), ..default() });
    // Bevy axes of the body: x forward, y = body z (up), −z = body y (left).
    commands.spawn((Transform::default(), Visibility::Hidden, Drone)).with_children(|c| {
        c.spawn((
            Mesh3d(meshes.add(Cuboid::new(0.14, 0.05, 0.09))),
            MeshMaterial3d(body.clone()),
            Transform::default(),
        ));
        c.spawn((
            Mesh3d(meshes.add(Cuboid::new(0.05, 0.03, 0.03))),
            MeshMaterial3d(nose),
            Transform::from_xyz(0.09, 0.0, 0.0),
        ));
        for k in 0..4 {
            let a = std::f32::consts::FRAC_PI_4 + k as f32 * std::f32::consts::FRAC_PI_2;
            let (s, c2) = a.sin_cos();
            let arm = 0.12;
            c.spawn((
                Mesh3d(meshes.add(Cuboid::new(arm, 0.015, 0.02))),
                MeshMaterial3d(body.clone()),
                Transform::from_xyz(c2 * arm * 0.5, 0.0, -s * arm * 0.5).with_rotation(Quat::from_rotation_y(a)),
            ));
            c.spawn((
                Mesh3d(meshes.add(Cylinder::new(0.065, 0.005))),
                MeshMaterial3d(rotor.clone()),
                Transform::from_xyz(c2 * arm, 0.03, -s * arm),
            ));
        }
    });
}

fn draw_routine(
    doc: Res<Doc>,
    plans: Res<Plans>,
    sel: Res<Selection>,
    view: Res<ViewOptions>,
    mut gizmos: Gizmos,
    mut bold: Gizmos<super::drones::SelectedLine>,
) {
    let floor = doc.world.scene.bounds.min[2];
    let start = Vector3::from(doc.routine.start.pos);
    let iso = |p: &Vector3<f64>| Isometry3d::from_translation(to_bevy(p));
    gizmos.sphere(iso(&start), 0.18, Color::srgb(0.9, 0.9, 0.9));
    gizmos.line(to_bevy(&start), to_bevy(&Vector3::new(start.x, start.y, floor)), Color::srgba(1.0, 1.0, 1.0, 0.3));
    for (i, p) in doc.routine.primitives.iter().enumerate() {
        let t = Vector3::from(p.target);
        let flagged = doc.issues.iter().any(|x| x.primitive == Some(i));
        let color = if sel.primitive == Some(i) {
            Color::srgb(1.0, 0.95, 0.2)
        } else if flagged {
            Color::srgb(1.0, 0.2, 0.2)
        } else {
            maneuver_color(&p.maneuver)
        };
        gizmos.sphere(iso(&t), if sel.primitive == Some(i) { 0.3 } else { 0.22 }, color);
        gizmos.line(to_bevy(&t), to_bevy(&Vector3::new(t.x, t.y, floor)), color.with_alpha(0.45));
        gizmos.circle(
            Isometry3d::new(
                to_bevy(&Vector3::new(t.x, t.y, floor + 0.01)),
                Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2),
            ),
            0.25,
            color.with_alpha(0.45),
        );
    }
    // The flight: post-processed (coloured) once ready, else the primitives as planned (grey).
    if plans.post.is_some() {
        let clearance = doc.world.scene.drone_radius + doc.world.scene.safety_margin;
        let pts: Vec<(Vec3, Color)> = plans
            .flown
            .iter()
            .step_by(4)
            .map(|s| {
                let c = match view.color_by {
                    ColorBy::Speed => ramp(s.speed / doc.quad.v_max),
                    ColorBy::Clearance => {
                        if s.clearance < clearance {
                            Color::srgb(1.0, 0.1, 0.1)
                        } else {
                            ramp(1.0 - ((s.clearance - clearance) / 2.0).min(1.0) * 0.5)
                        }
                    }
                };
                (to_bevy(&s.pos), c)
            })
            .collect();
        // Bold among several drones (theirs are thin, in their colours).
        if doc.show.drones.len() > 1 {
            bold.linestrip_gradient(pts);
        } else {
            gizmos.linestrip_gradient(pts);
        }
    }
    // Until the final flight: what the planner has made so far (over a preview flight too).
    if plans.post.is_none() || plans.post_preview {
        // The model's frames: final ones bold, previews faint (their full-quality ones follow).
        for (g, preview) in plans.generated.iter().zip(plans.generated_preview.iter().chain(std::iter::repeat(&false)))
        {
            let c = if *preview { Color::srgba(0.55, 0.8, 1.0, 0.35) } else { Color::srgba(0.55, 0.85, 1.0, 0.95) };
            gizmos.linestrip(g.iter().map(to_bevy).collect::<Vec<Vec3>>(), c);
        }
        // Post-processed segments so far, primitive by primitive.
        for (pts, passed) in &plans.segments {
            let c = if *passed { Color::srgba(0.5, 1.0, 0.6, 0.9) } else { Color::srgba(1.0, 0.6, 0.3, 0.9) };
            gizmos.linestrip(pts.iter().map(to_bevy).collect::<Vec<Vec3>>(), c);
        }
        // The samples denoising now: each one's current estimate, faint; those the coarse
        // check rejects in red.
        if let Some(step) = &plans.step {
            let alpha = if step.preview { 0.25 } else { 0.35 };
            for (pts, rejected) in step.samples.iter().zip(&step.rejected).take(MAX_STREAMED) {
                let c =
                    if *rejected { Color::srgba(1.0, 0.3, 0.25, alpha) } else { Color::srgba(0.85, 0.9, 1.0, alpha) };
                gizmos.linestrip(pts.iter().map(to_bevy).collect::<Vec<Vec3>>(), c);
            }
        }
        for p in &plans.primitives {
            let pts: Vec<Vec3> = p.trajectory.sample(0.05).iter().map(|s| to_bevy(&s.pos)).collect();
            gizmos.linestrip(
                pts,
                if p.report.passed { Color::srgba(0.8, 0.8, 0.8, 0.6) } else { Color::srgba(1.0, 0.35, 0.3, 0.8) },
            );
        }
    }
}

/// Samples of a streamed denoising step drawn at most (the rest change the picture little and
/// cost the software rasterizer).
const MAX_STREAMED: usize = 64;

fn move_drone(
    plans: Res<Plans>,
    playback: Res<Playback>,
    mut drone: Query<(&mut Transform, &mut Visibility), With<Drone>>,
    mut gizmos: Gizmos,
) {
    let Ok((mut tf, mut vis)) = drone.single_mut() else { return };
    let Some(s) = plans.flown_at(playback.t) else {
        *vis = Visibility::Hidden;
        return;
    };
    *vis = Visibility::Visible;
    let (p, r) = (s.pos, s.rot);
    // Body axes in Bevy: the model's x forward, y up (= body z), z = −body y.
    let model = nalgebra::Matrix3::from_columns(&[
        r.column(0).into_owned(),
        r.column(2).into_owned(),
        -r.column(1).into_owned(),
    ]);
    *tf = Transform::from_translation(to_bevy(&p)).with_rotation(rotation_to_bevy(&model)).with_scale(Vec3::splat(2.0));
    let axis = |k: usize| r.column(k).into_owned();
    gizmos.arrow(to_bevy(&p), to_bevy(&(p + axis(0) * 0.6)), Color::srgb(0.95, 0.25, 0.25));
    gizmos.arrow(to_bevy(&p), to_bevy(&(p + axis(1) * 0.6)), Color::srgb(0.25, 0.9, 0.25));
    gizmos.arrow(to_bevy(&p), to_bevy(&(p + axis(2) * (0.3 + 0.05 * s.thrust))), Color::srgb(0.35, 0.55, 1.0));
}
