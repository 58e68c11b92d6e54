//! Live editing under stress: the editor's own planner systems (`request_plans`,
//! `receive_plans`) over the long-lived worker thread, without a window, with the shipped model,
//! driven by 1,000 random edits at random intervals. Nothing may panic or hang, nothing stale
//! may ever be shown, and what is shown at the end must be what a fresh generation and
//! post-processing of the final document give, bit for bit. Holds and the start's delay are
//! among the edits; lengthening one re-assembles the flight without sampling anything again.

use std::sync::Arc;
use std::time::{Duration, Instant};

use aerodm::corridor::CorridorBuilder;
use aerodm::editor::state::{Doc, PlanStatus, Planner, Plans, receive_plans, request_plans};
use aerodm::flight::Quadrotor;
use aerodm::maneuver::Library;
use aerodm::maneuver::classify::Classifier;
use aerodm::plan::generate::generate;
use aerodm::plan::live::per_primitive;
use aerodm::plan::{LabeledFrames, PostProcessor};
use aerodm::routine::{ANY, Edit, Primitive, Reach, Routine};
use aerodm::world::World;
use bevy::prelude::*;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn app() -> App {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let library = Library::builtin().unwrap();
    let routine = Routine::load(&root.join("assets/routines/factory5.json"), &library).unwrap();
    let world = World::load(&root.join("scenes/factory.json")).unwrap();
    let mut routine = routine;
    routine.primitives.truncate(3);
    let doc = Doc::new(routine, None, Arc::new(world), Arc::new(library), Quadrotor::default());
    let mut planner = Planner::with_shipped_model();
    assert!(planner.model.is_ok());
    // Small batches keep the 1,000 edits to minutes; the worker runs on its own thread.
    planner.generate.batch = 4;
    planner.preview_batch = 2;
    let mut app = App::new();
    app.insert_resource(doc)
        .insert_resource(planner)
        .init_resource::<Plans>()
        .init_resource::<Time>()
        .add_systems(Update, (request_plans, receive_plans).chain());
    app
}

/// A target near the factory's hall where the routine accepts it at `index` (inside, clear of
/// obstacles, within reach of its neighbours), if one of a few random tries is.
fn valid_target(doc: &Doc, rng: &mut ChaCha8Rng, apply: impl Fn(&mut Routine, [f64; 3])) -> Option<[f64; 3]> {
    for _ in 0..12 {
        let t = [rng.random_range(4.0..30.0), 6.5 + rng.random_range(-1.5..1.5), rng.random_range(1.5..3.0)];
        let mut r = doc.routine.clone();
        apply(&mut r, t);
        if r.issues(&doc.world, &Reach::default()).is_empty() {
            return Some(t);
        }
    }
    None
}

fn stays_valid(doc: &Doc, edit: &Edit) -> bool {
    let mut r = doc.routine.clone();
    edit.apply(&mut r).is_ok() && r.issues(&doc.world, &Reach::default()).is_empty()
}

/// One random edit of the document, as the panels and the viewport make them.
fn random_edit(doc: &mut Doc, rng: &mut ChaCha8Rng, drag: &mut u64) {
    let n = doc.routine.primitives.len();
    let names: Vec<String> = doc.library.names().into_iter().chain([ANY.to_string()]).collect();
    match rng.random_range(0..11) {
        0 if n < 5 => {
            let index = rng.random_range(0..=n);
            if let Some(t) = valid_target(doc, rng, |r, t| r.primitives.insert(index, Primitive::new(t, ANY))) {
                doc.edit(Edit::Insert { index, primitive: Primitive::new(t, ANY) }, None);
            }
        }
        1 if n > 0 => {
            // A drag: a few moves merged into one undo step.
            *drag += 1;
            let index = rng.random_range(0..n);
            for _ in 0..rng.random_range(1..4) {
                let from = doc.routine.primitives[index].target;
                let to = [from[0] + rng.random_range(-0.5..0.5), from[1] + rng.random_range(-0.5..0.5), from[2]];
                let e = Edit::SetTarget { index, from, to };
                if stays_valid(doc, &e) {
                    doc.edit(e, Some(*drag));
                }
            }
        }
        2 if n > 1 => {
            let index = rng.random_range(0..n);
            let e = Edit::Remove { index, primitive: doc.routine.primitives[index].clone() };
            if stays_valid(doc, &e) {
                doc.edit(e, None);
            }
        }
        3 if n > 1 => {
            let e = Edit::Move { from: rng.random_range(0..n), to: rng.random_range(0..n) };
            if stays_valid(doc, &e) {
                doc.edit(e, None);
            }
        }
        4 if n > 0 => {
            let index = rng.random_range(0..n);
            let to = names[rng.random_range(0..names.len())].clone();
            doc.edit(Edit::SetManeuver { index, from: doc.routine.primitives[index].maneuver.clone(), to }, None);
        }
        5 if n > 0 => {
            let index = rng.random_range(0..n);
            let to = [None, Some(false), Some(true)][rng.random_range(0..3)];
            doc.edit(Edit::SetMirrored { index, from: doc.routine.primitives[index].mirrored, to }, None);
        }
        6 if n > 0 => {
            let index = rng.random_range(0..n);
            let from = doc.routine.primitives[index].seed;
            doc.edit(Edit::SetSeed { index, from, to: from + 1 }, None);
        }
        7 => doc.undo(),
        8 => doc.redo(),
        9 if n > 0 => {
            // A hold started, lengthened or ended (the last primitive's too).
            let index = rng.random_range(0..n);
            let to = [0.0, 0.5, 2.0][rng.random_range(0..3)];
            doc.edit(Edit::SetHold { index, from: doc.routine.primitives[index].hold, to }, None);
        }
        10 => doc.edit(Edit::SetDelay { from: doc.routine.start.delay, to: rng.random_range(0.0..2.0) }, None),
        _ => {}
    }
}

/// What is shown must belong to the document as it is now: the plans are for its revision, at
/// most one flight per primitive, the final frames chained from the start (each primitive from
/// where the one before it ends), a flight from the start with one summary per primitive.
fn check_shown(app: &App) {
    let doc = app.world().resource::<Doc>();
    let plans = app.world().resource::<Plans>();
    if plans.revision != doc.revision && plans.revision != u64::MAX {
        // request_plans runs before receive_plans in the same update: never behind.
        panic!("plans of revision {} shown for revision {}", plans.revision, doc.revision);
    }
    let n = doc.routine.primitives.len();
    assert!(plans.generated.len() <= n, "{} primitives shown for {n}", plans.generated.len());
    let mut end = Vector3::from(doc.routine.start.pos);
    for (g, preview) in plans.generated.iter().zip(&plans.generated_preview) {
        if *preview {
            break;
        }
        assert!((g[0] - end).norm() < 1e-9, "a shown primitive does not start where the one before it ends");
        end = *g.last().unwrap();
    }
    if let Some(post) = &plans.post {
        assert!((post.trajectory.eval(0.0, 0) - Vector3::from(doc.routine.start.pos)).norm() < 1e-6);
        let prims: Vec<u32> = post.report.primitives.iter().filter_map(|s| s.primitive).collect();
        assert_eq!(prims.len(), n, "a flight of {} primitives shown for {n}", prims.len());
    }
}

#[test]
fn a_thousand_random_edits_never_show_a_stale_result_and_end_as_a_fresh_generation() {
    let mut app = app();
    let mut rng = ChaCha8Rng::seed_from_u64(35);
    let mut drag = 0;
    let t0 = Instant::now();
    for _ in 0..1000 {
        {
            let mut doc = app.world_mut().resource_mut::<Doc>();
            random_edit(&mut doc, &mut rng, &mut drag);
        }
        let wait = Duration::from_millis(rng.random_range(0..=200));
        let since = Instant::now();
        loop {
            app.update();
            check_shown(&app);
            if since.elapsed() >= wait {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    let edits_seconds = t0.elapsed().as_secs_f64();
    // The final document's flight, within a bounded time (no deadlock).
    let waited = Instant::now();
    loop {
        app.update();
        check_shown(&app);
        let plans = app.world().resource::<Plans>();
        if matches!(plans.status, PlanStatus::Done { .. } | PlanStatus::Failed(_) | PlanStatus::Idle) {
            break;
        }
        assert!(waited.elapsed() < Duration::from_secs(600), "the final plan did not arrive in 10 minutes");
        std::thread::sleep(Duration::from_millis(10));
    }
    let doc = app.world().resource::<Doc>();
    let plans = app.world().resource::<Plans>();
    let planner = app.world().resource::<Planner>();
    eprintln!(
        "1,000 edits in {edits_seconds:.0} s, final revision {} ({} primitives), {} primitives sampled at full quality, final plan {:.1} s after the last edit",
        doc.revision,
        doc.routine.primitives.len(),
        planner.sampled_primitives(),
        waited.elapsed().as_secs_f64()
    );
    assert!(matches!(plans.status, PlanStatus::Done { .. }), "the final document did not plan: {:?}", plans.status);
    // A fresh generation and post-processing of the final document give what is shown.
    let model = planner.model.as_ref().unwrap();
    let classifier = Classifier::new(&doc.library);
    let fresh = generate(model, &doc.world, &doc.routine, &planner.generate, &doc.library, &classifier, |_| {
        std::ops::ControlFlow::Continue(())
    })
    .unwrap();
    assert_eq!(plans.generated, per_primitive(&fresh.track), "the shown frames are not a fresh generation's");
    assert!(plans.generated_preview.iter().all(|p| !p), "a preview is still shown at the end");
    let frames = LabeledFrames::from_file(&fresh.frames, &doc.routine.scene).unwrap();
    let corridors = CorridorBuilder::new(&doc.world, planner.settings.post.corridor);
    let pp = PostProcessor::new(&corridors, doc.quad, planner.settings.post);
    let (_, post) = pp.run_incremental(&frames, &[], &mut |_| true).unwrap().unwrap();
    let shown = plans.post.as_ref().expect("a flight is shown");
    assert_eq!(shown.trajectory, post.trajectory, "the shown flight is not a fresh post-processing's");
}

/// Runs the app until the plan under way is done (or failed), at most 10 minutes.
fn settle(app: &mut App) {
    let since = Instant::now();
    loop {
        app.update();
        check_shown(app);
        let plans = app.world().resource::<Plans>();
        if matches!(plans.status, PlanStatus::Done { .. } | PlanStatus::Failed(_) | PlanStatus::Idle) {
            return;
        }
        assert!(since.elapsed() < Duration::from_secs(600), "no plan in 10 minutes");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// The constant pieces of the shown flight: `(start, length, position)`.
fn hovers(app: &App) -> Vec<(f64, f64, Vector3<f64>)> {
    let plans = app.world().resource::<Plans>();
    assert!(matches!(plans.status, PlanStatus::Done { .. }), "{:?}", plans.status);
    let traj = &plans.post.as_ref().expect("a flight").trajectory;
    let mut at = 0.0;
    let mut out = Vec::new();
    for p in &traj.pieces {
        if p.coeffs.iter().skip(1).all(|c| c.norm() == 0.0) {
            out.push((at, p.duration, p.coeffs[0]));
        }
        at += p.duration;
    }
    out
}

#[test]
fn a_hold_flies_as_an_exact_hover_and_lengthening_it_samples_nothing_again() {
    let mut app = app();
    {
        let mut doc = app.world_mut().resource_mut::<Doc>();
        doc.edit(Edit::SetHold { index: 0, from: 0.0, to: 1.0 }, None);
    }
    settle(&mut app);
    let first = hovers(&app);
    assert_eq!(first.len(), 1, "{first:?}");
    assert_eq!(first[0].1, 1.0);
    let sampled = app.world().resource::<Planner>().sampled_primitives();
    // Lengthen the hold, then delay the start: the frames are the same, only the flight's
    // timing changes.
    for edit in [Edit::SetHold { index: 0, from: 1.0, to: 2.5 }, Edit::SetDelay { from: 0.0, to: 0.75 }] {
        app.world_mut().resource_mut::<Doc>().edit(edit, None);
        settle(&mut app);
    }
    let now = hovers(&app);
    assert_eq!(app.world().resource::<Planner>().sampled_primitives(), sampled, "nothing sampled again");
    assert_eq!(now.len(), 2, "{now:?}");
    assert_eq!((now[0].0, now[0].1), (0.0, 0.75));
    let start = Vector3::from(app.world().resource::<Doc>().routine.start.pos);
    assert!((now[0].2 - start).norm() < 1e-9);
    assert_eq!(now[1].1, 2.5);
    assert!((now[1].2 - first[0].2).norm() < 1e-9, "the same place: {} and {}", now[1].2, first[0].2);
    // As a fresh generation and post-processing of the document make it.
    let doc = app.world().resource::<Doc>();
    let planner = app.world().resource::<Planner>();
    let classifier = Classifier::new(&doc.library);
    let fresh = generate(
        planner.model.as_ref().unwrap(),
        &doc.world,
        &doc.routine,
        &planner.generate,
        &doc.library,
        &classifier,
        |_| std::ops::ControlFlow::Continue(()),
    )
    .unwrap();
    let frames = LabeledFrames::from_file(&fresh.frames, &doc.routine.scene).unwrap();
    let corridors = CorridorBuilder::new(&doc.world, planner.settings.post.corridor);
    let pp = PostProcessor::new(&corridors, doc.quad, planner.settings.post);
    let (_, post) = pp.run_incremental(&frames, &[], &mut |_| true).unwrap().unwrap();
    let shown = app.world().resource::<Plans>().post.as_ref().unwrap();
    assert_eq!(shown.trajectory, post.trajectory, "the shown flight is not a fresh post-processing's");
}
