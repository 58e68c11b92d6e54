//! `aerodm bench generate`: guided sampling of one primitive at several batch sizes, and of a
//! 10-primitive routine.

use std::ops::ControlFlow;
use std::path::Path;

use crate::diffusion::guidance::GuidanceConfig;
use crate::diffusion::sampler::Model;
use crate::eval::collision::{TargetRule, targets};
use crate::maneuver::Library;
use crate::maneuver::classify::Classifier;
use crate::plan::generate::{Ask, FrameChain, GenerateSettings, Venue, generate as generate_routine, step};
use crate::routine::Routine;
use crate::world::World;

/// `aerodm bench generate`: one guided primitive with model `m` (loaded from `dir`) at several
/// batch sizes (and per denoising step, guided and not), and a 10-primitive routine at the
/// default batch in `world` (named `scene` in the routine).
pub fn run(m: &Model, dir: &Path, scene: &str, world: &World, batches: &[usize]) -> anyhow::Result<serde_json::Value> {
    let venue = Venue::new(world)?;
    let start = &world.scene.start;
    let tg = targets(world, start.pos.into(), start.yaw, 10, &TargetRule::default(), 0);
    let track = FrameChain::hover(start.pos.into(), start.yaw);
    let g = GuidanceConfig::default();
    let steps = m.schedule.steps();
    let mut rows = Vec::new();
    for &b in batches {
        let copies = vec![&track; b];
        let ask = Ask { target: tg[0], action: None, time: 0.0 };
        let time = |guided: bool| -> anyhow::Result<f64> {
            let t = std::time::Instant::now();
            step(m, &venue, &copies, ask, guided.then_some(&g), 1, |_, _| ControlFlow::Continue(()))?;
            Ok(t.elapsed().as_secs_f64())
        };
        let guided = time(true)?;
        let plain = time(false)?;
        let n_guided = m.network_passes(Some(&g));
        eprintln!(
            "B = {b}: guided primitive {guided:.3} s ({:.1} ms per network pass), unguided {plain:.3} s ({:.1} ms per step)",
            1e3 * guided / n_guided as f64,
            1e3 * plain / steps as f64
        );
        rows.push(serde_json::json!({ "batch": b, "guided_s": guided, "guided_ms_per_pass": 1e3 * guided / n_guided as f64, "network_passes": n_guided, "unguided_s": plain, "unguided_ms_per_step": 1e3 * plain / steps as f64 }));
    }
    let lib = Library::builtin()?;
    let classifier = Classifier::new(&lib);
    let mut routine = Routine::new(scene, world);
    routine.primitives =
        tg.iter().map(|p| crate::routine::Primitive::new([p.x, p.y, p.z], crate::routine::ANY)).collect();
    let settings = GenerateSettings::default();
    let t = std::time::Instant::now();
    let r = generate_routine(m, world, &routine, &settings, &lib, &classifier, |_| ControlFlow::Continue(()));
    let secs = t.elapsed().as_secs_f64();
    let outcome = match &r {
        Ok(g) => format!("{} frames", g.frames.positions.len()),
        Err(e) => format!("failed: {e}"),
    };
    eprintln!("10-primitive routine in {scene} at B = {}: {secs:.1} s ({outcome})", settings.batch);
    Ok(serde_json::json!({
        "model": { "dir": dir, "d_model": m.file.model.d_model, "layers": m.file.model.layers, "heads": m.file.model.heads, "ff": m.file.model.ff, "diffusion_steps": steps },
        "scene": world.scene.name,
        "guidance": g,
        "primitive": rows,
        "routine_10": { "batch": settings.batch, "seconds": secs, "outcome": outcome },
        "threads": rayon::current_num_threads(),
    }))
}
