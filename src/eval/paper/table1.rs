//! Part 5, Table I: the runs of [`crate::eval::collision`] (kept beside the report as
//! `collision.runs.json`, resumable) rendered with the paper's table beside them.

use super::table;
use crate::eval::collision::{Run, Variant, median_spread, ordering, render};

/// The paper's Table I: venue (ours, the paper's name), variant, then (median, spread) at
/// N_aero = 1, 2, 3, 5, 10.
pub const PAPER: [(&str, &str, Variant, [(f64, f64); 5]); 9] = [
    ("forest", "Random Forest", Variant::Ours, [(99.9, 0.1), (99.8, 0.2), (99.7, 0.3), (99.7, 0.3), (99.4, 0.6)]),
    ("forest", "Random Forest", Variant::UnGuided, [(51.8, 8.0), (7.0, 3.0), (3.1, 2.1), (0.7, 0.7), (0.0, 0.0)]),
    ("forest", "Random Forest", Variant::UnCheck, [(97.7, 2.1), (85.4, 4.2), (79.9, 5.7), (72.0, 6.0), (53.6, 9.4)]),
    ("factory", "Outdoor Factory", Variant::Ours, [(100.0, 0.0), (99.9, 0.1), (99.8, 0.2), (99.5, 0.5), (97.2, 2.8)]),
    ("factory", "Outdoor Factory", Variant::UnGuided, [(57.5, 3.5), (9.7, 0.9), (5.8, 1.2), (0.0, 0.0), (0.0, 0.0)]),
    ("factory", "Outdoor Factory", Variant::UnCheck, [(97.0, 1.0), (82.5, 1.7), (61.9, 3.3), (23.9, 3.3), (7.0, 1.6)]),
    ("workshop", "Indoor Workshop", Variant::Ours, [(99.9, 0.1), (100.0, 0.0), (97.9, 2.1), (98.4, 1.6), (97.1, 2.9)]),
    (
        "workshop",
        "Indoor Workshop",
        Variant::UnGuided,
        [(65.7, 18.1), (43.3, 20.3), (15.4, 9.8), (10.7, 8.5), (0.4, 0.4)],
    ),
    (
        "workshop",
        "Indoor Workshop",
        Variant::UnCheck,
        [(81.1, 12.3), (62.9, 19.9), (35.6, 17.0), (26.0, 16.5), (2.6, 2.6)],
    ),
];

/// The paper's N_aero columns.
pub const N_AERO: [usize; 5] = [1, 2, 3, 5, 10];

/// Ours's bar per venue: ≥ 99 % at N_aero 1–5 and ≥ 97 % at 10 (medians over seeds), and how
/// many seeds are in; `None` where a column has no run yet.
pub fn bar(runs: &[Run], venue: &str) -> Option<(bool, Vec<f64>, usize)> {
    let ours: Vec<&Run> = runs.iter().filter(|r| r.venue == venue && r.variant == Variant::Ours).collect();
    let mut medians = Vec::new();
    for n in N_AERO {
        let v: Vec<f64> = ours.iter().filter_map(|r| r.success.get(n - 1)).map(|x| 100.0 * x).collect();
        if v.is_empty() {
            return None;
        }
        medians.push(median_spread(&v).0);
    }
    let ok = medians.iter().zip(N_AERO).all(|(m, n)| *m >= if n == 10 { 97.0 } else { 99.0 });
    Some((ok, medians, ours.len()))
}

/// The section. `runs`: the kept runs made with the current weights and protocol; `expected`:
/// how many the whole table has.
pub fn render_section(runs: &[Run], venues: &[String], expected: usize, command: &str, batch: usize) -> String {
    let mut s = "## 5. Collision avoidance (Table I)\n\n".to_string();
    let secs: f64 = runs.iter().map(|r| r.seconds).sum();
    s += &format!(
        "*{}* `{command}` — {} of {expected} runs (venue × variant × seed) done, B = {batch}, seeds 0–4; {:.0} s of compute ({}). The protocol and per-run details: `collision.md` (written when every run is done).\n\n",
        if runs.len() >= expected { "Made by" } else { "Partly made (resumable) by" },
        runs.len(),
        secs,
        super::fmt_duration(secs)
    );
    s += "**Ours** (median over seeds ± the largest deviation of a seed from it):\n\n";
    s += &render(runs, &N_AERO, venues);
    s += "\n**The paper's Table I:**\n\n";
    let rows: Vec<Vec<String>> = PAPER
        .iter()
        .filter(|p| venues.iter().any(|v| v == p.0))
        .map(|(v, name, var, cells)| {
            std::iter::once(format!("{v} ({name})"))
                .chain(std::iter::once(var.label().to_string()))
                .chain(cells.iter().map(|(m, sp)| format!("{m:.1} ± {sp:.1}")))
                .collect()
        })
        .collect();
    s += &table(&["venue", "variant", "1 (%)", "2 (%)", "3 (%)", "5 (%)", "10 (%)"], &rows);
    s += "\nThe paper's order (Ours > UnCheck > UnGuided), on our medians:\n\n";
    s += &ordering(runs, &N_AERO, venues);
    s += "\nThe bar (Ours ≥ 99 % at N_aero 1–5 and ≥ 97 % at 10 in every venue):\n\n";
    let seeds = expected / (3 * venues.len()).max(1);
    for v in venues {
        s += &match bar(runs, v) {
            Some((ok, m, n)) => format!(
                "- {v}: {} ({})\n",
                if n < seeds {
                    format!("not complete yet, {n} of {seeds} seeds so far")
                } else {
                    super::verdict(ok).into()
                },
                m.iter().zip(N_AERO).map(|(m, n)| format!("{n}: {m:.1} %")).collect::<Vec<_>>().join(", ")
            ),
            None => format!("- {v}: not yet run\n"),
        };
    }
    s.push('\n');
    s
}
