//! Changes of a show, each undoable through a [`History`](crate::routine::History): an edit of
//! one drone's own routine (any [`Edit`]), drones added, removed, renamed (the copies that follow
//! one follow it under its new name), a drone's colour or copy settings changed (a copy made a
//! routine of its own), the separation changed. An edit that would leave the show invalid — a
//! copy of nobody, a loop of copies, two drones of one name, a drone removed that others copy —
//! is refused and changes nothing.

use super::{Drone, Flight, MAX_DRONES, Show};
use crate::routine::{Edit, EditError, MAX_HOLD, ROUTINE_FORMAT, Routine, Undoable, valid_hold};

/// One change of a show.
#[derive(Debug, Clone, PartialEq)]
pub enum ShowEdit {
    /// An edit of a drone's own routine ([`Edit::Rename`] renames the show).
    Routine {
        /// The drone (it has a routine of its own).
        drone: usize,
        /// The edit.
        edit: Edit,
    },
    /// A drone added at `index`.
    Insert {
        /// Where.
        index: usize,
        /// What.
        drone: Drone,
    },
    /// The drone at `index` removed (refused while another drone copies it).
    Remove {
        /// Where.
        index: usize,
        /// What was there.
        drone: Drone,
    },
    /// A drone's colour, copy settings, or kind (a copy made a routine of its own) changed; its
    /// name stays ([`ShowEdit::Rename`] renames).
    Set {
        /// Which drone.
        index: usize,
        /// Before.
        from: Box<Drone>,
        /// After.
        to: Box<Drone>,
    },
    /// A drone renamed, and the copies that follow it with it.
    Rename {
        /// Which drone.
        index: usize,
        /// Before.
        from: String,
        /// After.
        to: String,
    },
    /// The show's separation changed (m).
    SetSeparation {
        /// Before.
        from: f64,
        /// After.
        to: f64,
    },
}

/// The routine a drone's own flight makes in `show` (the show's venue and name).
fn as_routine(show: &Show, f: &Flight) -> Routine {
    Routine {
        format: ROUTINE_FORMAT.into(),
        version: 1,
        name: show.name.clone(),
        scene: show.scene.clone(),
        start: f.start,
        primitives: f.primitives.clone(),
        seed: f.seed,
        end: f.end,
        export: None,
    }
}

impl ShowEdit {
    /// The edit that undoes this one.
    pub fn inverse(&self) -> ShowEdit {
        match self.clone() {
            ShowEdit::Routine { drone, edit } => ShowEdit::Routine { drone, edit: edit.inverse() },
            ShowEdit::Insert { index, drone } => ShowEdit::Remove { index, drone },
            ShowEdit::Remove { index, drone } => ShowEdit::Insert { index, drone },
            ShowEdit::Set { index, from, to } => ShowEdit::Set { index, from: to, to: from },
            ShowEdit::Rename { index, from, to } => ShowEdit::Rename { index, from: to, to: from },
            ShowEdit::SetSeparation { from, to } => ShowEdit::SetSeparation { from: to, to: from },
        }
    }

    /// The drones whose flights this edit changes (indices in the show after it), followers
    /// included; `None`: every drone (the drones were added, removed or reordered).
    pub fn affected(&self, after: &Show) -> Option<Vec<usize>> {
        match self {
            ShowEdit::Routine { edit: Edit::Rename { .. }, .. }
            | ShowEdit::Rename { .. }
            | ShowEdit::SetSeparation { .. } => Some(Vec::new()),
            ShowEdit::Routine { drone: index, .. } | ShowEdit::Set { index, .. } => {
                let mut v = vec![*index];
                v.extend(after.followers(*index));
                Some(v)
            }
            ShowEdit::Insert { .. } | ShowEdit::Remove { .. } => None,
        }
    }

    /// Applies the edit, or says why it does not fit (the show is then unchanged).
    pub fn apply(&self, show: &mut Show) -> Result<(), EditError> {
        let fail = |reason: String| Err(EditError { edit: format!("{self:?}"), reason });
        let n = show.drones.len();
        match self {
            ShowEdit::Routine { drone, edit } => {
                let Some(f) = show.drones.get(*drone).and_then(|d| d.routine.as_ref()) else {
                    return fail(format!("drone {drone} has no routine of its own (of {n} drones)"));
                };
                let mut r = as_routine(show, f);
                edit.apply(&mut r)?;
                show.name = r.name;
                show.drones[*drone].routine =
                    Some(Flight { start: r.start, primitives: r.primitives, seed: r.seed, end: r.end });
            }
            ShowEdit::Insert { index, drone } => {
                if *index > n || n >= MAX_DRONES {
                    return fail(format!("index {index} with {n} drones (at most {MAX_DRONES})"));
                }
                let mut next = show.clone();
                next.drones.insert(*index, drone.clone());
                if let Err(reason) = next.check_drones() {
                    return fail(reason);
                }
                *show = next;
            }
            ShowEdit::Remove { index, .. } => {
                if *index >= n || n == 1 {
                    return fail(format!("index {index} with {n} drones (a show keeps one)"));
                }
                let name = &show.drones[*index].name;
                if let Some(d) = show.drones.iter().find(|d| d.copy.as_ref().is_some_and(|c| &c.of == name)) {
                    return fail(format!("{:?} copies {name:?}: make it a routine of its own first", d.name));
                }
                show.drones.remove(*index);
            }
            ShowEdit::Set { index, from, to } => {
                if *index >= n {
                    return fail(format!("index {index} ≥ {n} drones"));
                }
                if to.name != from.name || show.drones[*index].name != from.name {
                    return fail("a drone is renamed with ShowEdit::Rename".into());
                }
                let mut next = show.clone();
                next.drones[*index] = (**to).clone();
                if let Err(reason) = next.check_drones() {
                    return fail(reason);
                }
                *show = next;
            }
            ShowEdit::Rename { index, from, to } => {
                if *index >= n || show.drones[*index].name != *from {
                    return fail(format!("no drone {from:?} at {index}"));
                }
                let mut next = show.clone();
                next.drones[*index].name = to.clone();
                for d in &mut next.drones {
                    if let Some(c) = &mut d.copy
                        && c.of == *from
                    {
                        c.of = to.clone();
                    }
                }
                if let Err(reason) = next.check_drones() {
                    return fail(reason);
                }
                *show = next;
            }
            ShowEdit::SetSeparation { to, .. } => {
                if !(to.is_finite() && (0.0..=100.0).contains(to)) {
                    return fail(format!("a separation of {to} m (expected 0 to 100 m)"));
                }
                show.separation = *to;
            }
        }
        Ok(())
    }
}

impl Undoable for ShowEdit {
    type Doc = Show;

    fn apply_to(&self, doc: &mut Show) -> Result<(), EditError> {
        self.apply(doc)
    }

    fn undo_edit(&self) -> ShowEdit {
        self.inverse()
    }

    /// The same drone's routine edited again as its routine merges, a drone's settings set
    /// again (a slider dragged), the separation set again.
    fn absorb(&mut self, next: &ShowEdit) -> bool {
        match (self, next) {
            (ShowEdit::Routine { drone: a, edit }, ShowEdit::Routine { drone: b, edit: e }) if a == b => edit.absorb(e),
            (ShowEdit::Set { index: a, to, .. }, ShowEdit::Set { index: b, to: new, .. }) if a == b => {
                *to = new.clone();
                true
            }
            (ShowEdit::SetSeparation { to, .. }, ShowEdit::SetSeparation { to: new, .. }) => {
                *to = *new;
                true
            }
            _ => false,
        }
    }
}

impl Show {
    /// The drones that follow drone `i`, directly or through other copies.
    pub fn followers(&self, i: usize) -> Vec<usize> {
        let Some(name) = self.drones.get(i).map(|d| d.name.clone()) else { return Vec::new() };
        let mut out: Vec<usize> = Vec::new();
        let mut names = vec![name];
        while let Some(n) = names.pop() {
            for (k, d) in self.drones.iter().enumerate() {
                if d.copy.as_ref().is_some_and(|c| c.of == n) && !out.contains(&k) && k != i {
                    out.push(k);
                    names.push(d.name.clone());
                }
            }
        }
        out.sort();
        out
    }

    /// What makes the drones invalid as a set (names, kinds, copies' leaders and loops, their
    /// offsets, planes and delays), if anything: the checks [`Show::validate`] makes of them,
    /// without a file to name — so that an edited show always saves as a file that opens.
    pub fn check_drones(&self) -> Result<(), String> {
        for (i, d) in self.drones.iter().enumerate() {
            if d.name.trim().is_empty() || d.name.len() > 64 || d.name.chars().any(|c| c.is_control()) {
                return Err(format!("drone {}: a name of 1 to 64 printable characters, got {:?}", i + 1, d.name));
            }
            if self.drones[..i].iter().any(|o| o.name == d.name) {
                return Err(format!("two drones named {:?}", d.name));
            }
            match (&d.routine, &d.copy) {
                (Some(_), None) => {}
                (None, Some(c)) => {
                    if self.index_of(&c.of).is_none() || c.of == d.name {
                        return Err(format!("{:?} copies {:?}, not another drone of the show", d.name, c.of));
                    }
                }
                _ => return Err(format!("{:?}: exactly one of a routine and a copy", d.name)),
            }
        }
        for i in 0..self.drones.len() {
            self.leaders(i).map_err(|chain| format!("{:?}: {chain}", self.drones[i].name))?;
        }
        for (i, d) in self.drones.iter().enumerate() {
            let Some(c) = &d.copy else { continue };
            let name = &d.name;
            if let Some((field, expected, got)) = c.problem() {
                return Err(format!("{name:?}: `{field}`: expected {expected}, got {got}"));
            }
            let delay = self.routine(i).map_or(f64::NAN, |r| r.start.delay);
            if !valid_hold(delay) {
                return Err(format!(
                    "{name:?}: a start delay of at most {MAX_HOLD} s with its leaders', got {delay} s"
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::routine::{History, Primitive};
    use crate::show::{Colour, Copy};

    fn show() -> Show {
        let r: Routine = serde_json::from_value(serde_json::json!({
            "format": "aerodm.routine", "version": 1, "scene": "factory",
            "start": { "pos": [2.0, 6.5, 1.5] },
            "primitives": [ { "target": [7.0, 6.5, 1.5], "maneuver": "power_loop" } ]
        }))
        .unwrap();
        Show::from_routine(r)
    }

    fn wing(of: &str, name: &str) -> Drone {
        Drone {
            name: name.into(),
            colour: Colour::palette(2),
            routine: None,
            copy: Some(Copy { of: of.into(), offset: [0.0, -3.0, 0.0], mirror: None, delay: 0.0 }),
        }
    }

    #[test]
    fn every_show_edit_undoes_and_redoes_exactly() {
        let base = show();
        let lead = base.drones[0].clone();
        let mut moved = wing("drone 1", "wing");
        moved.copy.as_mut().unwrap().delay = 2.0;
        let edits = vec![
            ShowEdit::Insert { index: 1, drone: wing("drone 1", "wing") },
            ShowEdit::Routine {
                drone: 0,
                edit: Edit::Insert { index: 1, primitive: Primitive::new([12.0, 6.5, 2.0], "barrel_roll") },
            },
            ShowEdit::Set { index: 1, from: Box::new(wing("drone 1", "wing")), to: Box::new(moved.clone()) },
            ShowEdit::Insert { index: 2, drone: wing("wing", "tail") },
            ShowEdit::Rename { index: 0, from: "drone 1".into(), to: "lead".into() },
            ShowEdit::SetSeparation { from: 1.0, to: 2.0 },
            ShowEdit::Routine { drone: 0, edit: Edit::Rename { from: String::new(), to: "named".into() } },
        ];
        let (mut s, mut h) = (base.clone(), History::<ShowEdit>::default());
        let mut states = vec![s.clone()];
        for e in &edits {
            h.apply(&mut s, e.clone(), None).unwrap();
            states.push(s.clone());
        }
        assert_eq!(s.drones[1].copy.as_ref().unwrap().of, "lead", "a rename carries the copies with it");
        assert_eq!(s.drones[2].copy.as_ref().unwrap().of, "wing");
        assert_eq!(s.name, "named");
        assert_eq!(s.followers(0), vec![1, 2]);
        s.validate(std::path::Path::new("s.json"), &crate::maneuver::Library::builtin().unwrap()).unwrap();
        for want in states.iter().rev().skip(1) {
            h.undo(&mut s).unwrap();
            assert_eq!(&s, want);
        }
        assert_eq!(s.drones, vec![lead]);
        for want in states.iter().skip(1) {
            h.redo(&mut s).unwrap();
            assert_eq!(&s, want);
        }
    }

    #[test]
    fn an_edit_that_would_break_the_show_is_refused_and_changes_nothing() {
        let mut s = show();
        ShowEdit::Insert { index: 1, drone: wing("drone 1", "wing") }.apply(&mut s).unwrap();
        let before = s.clone();
        // Numbers a file could not hold: an offset past any venue, a delay past the longest
        // hold, a mirror plane with no normal.
        let mut far = s.drones[1].clone();
        far.copy.as_mut().unwrap().offset[0] = 1e300;
        let mut late = s.drones[1].clone();
        late.copy.as_mut().unwrap().delay = MAX_HOLD + 1.0;
        let mut flat_mirror = wing("drone 1", "m");
        flat_mirror.copy.as_mut().unwrap().mirror = Some(crate::show::Plane { point: [0.0; 3], normal: [0.0; 3] });
        let refused = [
            ShowEdit::Remove { index: 0, drone: s.drones[0].clone() },
            ShowEdit::Insert { index: 2, drone: wing("nobody", "x") },
            ShowEdit::Insert { index: 2, drone: wing("drone 1", "wing") },
            ShowEdit::Set { index: 0, from: Box::new(s.drones[0].clone()), to: Box::new(wing("wing", "drone 1")) },
            ShowEdit::Rename { index: 1, from: "wing".into(), to: "drone 1".into() },
            ShowEdit::Routine { drone: 1, edit: Edit::SetDelay { from: 0.0, to: 1.0 } },
            ShowEdit::SetSeparation { from: 1.0, to: f64::NAN },
            ShowEdit::Set { index: 1, from: Box::new(s.drones[1].clone()), to: Box::new(far.clone()) },
            ShowEdit::Set { index: 1, from: Box::new(s.drones[1].clone()), to: Box::new(late.clone()) },
            ShowEdit::Insert { index: 2, drone: flat_mirror.clone() },
        ];
        for e in refused {
            assert!(e.apply(&mut s).is_err(), "{e:?} applied");
            assert_eq!(s, before, "{e:?} changed the show");
        }
        // Remove the copy, then the leader may go... but not the last drone.
        ShowEdit::Remove { index: 1, drone: s.drones[1].clone() }.apply(&mut s).unwrap();
        assert!(ShowEdit::Remove { index: 0, drone: s.drones[0].clone() }.apply(&mut s).is_err());
    }

    #[test]
    fn a_slider_drag_is_one_undo_step() {
        let mut s = show();
        let mut h = History::<ShowEdit>::default();
        h.apply(&mut s, ShowEdit::Insert { index: 1, drone: wing("drone 1", "wing") }, None).unwrap();
        let start = s.clone();
        for k in 1..=10 {
            let from = s.drones[1].clone();
            let mut to = from.clone();
            to.copy.as_mut().unwrap().offset[1] = -3.0 - 0.1 * k as f64;
            h.apply(&mut s, ShowEdit::Set { index: 1, from: Box::new(from), to: Box::new(to) }, Some(7)).unwrap();
        }
        assert!((s.drones[1].copy.as_ref().unwrap().offset[1] + 4.0).abs() < 1e-12);
        h.undo(&mut s).unwrap();
        assert_eq!(s, start);
    }
}
