//! The plans a controlling session has uploaded: checked once on upload, kept with their
//! verdict, at most [`MAX_PLANS`] per session and freed when the session ends (they were
//! kept forever: eight 4 MB uploads held 613 MB).

use std::collections::VecDeque;
use std::sync::Arc;

use crate::protocol::{Limits, Violation};
use crate::safety::check_plan;
use scr_core::data::PlanScoring;

/// Plans kept per session; a further upload forgets the oldest.
pub const MAX_PLANS: usize = 8;

/// An uploaded plan and its verdict.
#[derive(Clone, Debug)]
pub enum Stored {
    /// Within the rig's limits: may be executed (shared with the streaming thread), with
    /// what its run is scored against when the client said.
    Valid(Arc<Vec<Vec<f64>>>, Option<Arc<PlanScoring>>),
    /// Refused: only the violations are kept, never the setpoints.
    Rejected(Vec<Violation>),
}

/// One session's plans, oldest first.
#[derive(Debug, Default)]
pub struct PlanStore {
    plans: VecDeque<(String, Stored)>,
}

impl PlanStore {
    /// Checks a plan and stores it (or its violations) under `id`, replacing an earlier plan
    /// of that id: after a rejected re-upload, `execute` must not stream the old plan.
    /// Returns the violations.
    pub fn upload(
        &mut self,
        id: &str,
        dt: f64,
        pressures: Vec<Vec<f64>>,
        scoring: Option<PlanScoring>,
        limits: &Limits,
        rest: &[f64],
    ) -> Vec<Violation> {
        let violations = check_plan(&pressures, dt, limits, rest);
        let stored = if violations.is_empty() {
            Stored::Valid(Arc::new(pressures), scoring.map(Arc::new))
        } else {
            Stored::Rejected(violations.clone())
        };
        self.plans.retain(|(k, _)| k != id);
        if self.plans.len() >= MAX_PLANS {
            self.plans.pop_front();
        }
        self.plans.push_back((id.to_owned(), stored));
        violations
    }

    /// Forgets the plan under `id` (every plan where `id` is `None`): what a refused upload
    /// leaves, so that `execute` never streams an older plan under an id whose re-upload was
    /// refused (`protocol::refused_upload`).
    pub fn forget(&mut self, id: Option<&str>) {
        match id {
            Some(id) => self.plans.retain(|(k, _)| k != id),
            None => self.plans.clear(),
        }
    }

    /// The plan stored under `id`.
    pub fn get(&self, id: &str) -> Option<&Stored> {
        self.plans.iter().find(|(k, _)| k == id).map(|(_, s)| s)
    }

    /// Plans kept.
    pub fn len(&self) -> usize {
        self.plans.len()
    }

    /// Whether none are kept.
    pub fn is_empty(&self) -> bool {
        self.plans.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safety::tests::limits;

    #[test]
    fn the_store_is_capped_and_a_rejected_reupload_replaces_the_plan() {
        let mut s = PlanStore::default();
        let good = vec![vec![0.01; 4]; 10];
        for i in 0..MAX_PLANS + 3 {
            assert!(
                s.upload(&format!("p{i}"), 0.02, good.clone(), None, &limits(), &[0.0; 4])
                    .is_empty()
            );
        }
        assert_eq!(s.len(), MAX_PLANS);
        assert!(s.get("p0").is_none(), "the oldest is forgotten");
        assert!(matches!(s.get(&format!("p{}", MAX_PLANS + 2)), Some(Stored::Valid(..))));
        assert!(!s.upload("p5", 0.01, good, None, &limits(), &[0.0; 4]).is_empty());
        assert!(matches!(s.get("p5"), Some(Stored::Rejected(v)) if !v.is_empty()));
        assert_eq!(s.len(), MAX_PLANS);
    }
}
