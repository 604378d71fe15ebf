//! How far ahead of the frame it answers a re-plan starts, sized to the controller's own
//! latency. A re-plan answers the frame of step `k` with commands from `k + lead` on; the
//! rig refuses an amendment whose first step is already due (`amend_late`) and the correction
//! is lost. A browser on a busy laptop can take longer than the tracker's 3 steps (60 ms)
//! from a telemetry frame to its amendment at the bridge (measured: 25 of 39 late with both
//! cores busy, round trips of 71 ms mean), so the lead follows the bridge's answers: after a
//! late one it grows by 2 steps (up to [`Lead::MAX`]); when the last [`Lead::WINDOW`] taken
//! ones all came at least [`Lead::SPARE`] steps early (the bridge says by how much,
//! `amended.next_step`), it shrinks by one, never below the configured lead. Shorter is better
//! while it is in time: the correction acts sooner.

use std::collections::VecDeque;

/// The rig's answer to one amendment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AmendAnswer {
    /// Taken `spare` steps before its first step was due (`None`: the rig did not say).
    Taken {
        /// `from_step - next_step` of the rig's `amended`.
        spare: Option<usize>,
    },
    /// Refused: its first step was already due or past.
    Late,
}

/// The lead of a closed loop's re-plans, in steps, adapted to its amendments' fate.
#[derive(Clone, Debug, PartialEq)]
pub struct Lead {
    /// The configured lead: the shortest.
    base: usize,
    /// The lead now.
    now: usize,
    /// Steps to spare of the last taken amendments.
    spare: VecDeque<usize>,
}

impl Lead {
    /// The longest lead, steps (300 ms): beyond it the loop corrects too late to matter.
    pub const MAX: usize = 15;
    /// Taken amendments looked at before shrinking.
    pub const WINDOW: usize = 10;
    /// Steps to spare that every one of them must have had.
    pub const SPARE: usize = 3;

    /// Starts at (and never goes below) `base` steps.
    pub fn new(base: usize) -> Self {
        Self {
            base,
            now: base,
            spare: VecDeque::new(),
        }
    }

    /// Starts at `start` steps (at least `base`) and shrinks from there to `base` as
    /// amendments come early enough: for a controller whose first frames are slower than the
    /// rest (a page still busy with its own start).
    pub fn starting_at(base: usize, start: usize) -> Self {
        Self {
            now: start.max(base),
            ..Self::new(base)
        }
    }

    /// The lead now, steps.
    pub fn steps(&self) -> usize {
        self.now
    }

    /// Follows the rig's answer to an amendment.
    pub fn answered(&mut self, answer: AmendAnswer) {
        match answer {
            AmendAnswer::Taken { spare } => self.taken(spare),
            AmendAnswer::Late => self.late(),
        }
    }

    /// Taken `spare` steps early (`None`: the rig did not say; the lead stays).
    fn taken(&mut self, spare: Option<usize>) {
        let Some(spare) = spare else { return };
        self.spare.push_back(spare);
        if self.spare.len() > Self::WINDOW {
            self.spare.pop_front();
        }
        if self.now > self.base && self.spare.len() == Self::WINDOW && self.spare.iter().all(|&s| s >= Self::SPARE) {
            self.spare.clear();
            self.now -= 1;
        }
    }

    /// An amendment came late.
    fn late(&mut self) {
        self.spare.clear();
        self.now = (self.now + 2).min(Self::MAX.max(self.base));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn late_grows_it_and_ten_with_room_shrink_it_to_no_less_than_the_base() {
        let mut lead = Lead::new(3);
        lead.answered(AmendAnswer::Late);
        assert_eq!(lead.steps(), 5);
        for _ in 0..10 {
            lead.answered(AmendAnswer::Late);
        }
        assert_eq!(lead.steps(), Lead::MAX, "at most 15 steps");
        // Nine with room to spare and one tight: no change; nine more with room still hold
        // the tight one among the last ten; the tenth shrinks it by one.
        for spare in [4, 4, 4, 4, 4, 4, 4, 4, 4, 1] {
            lead.answered(AmendAnswer::Taken { spare: Some(spare) });
        }
        assert_eq!(lead.steps(), 15);
        for _ in 0..9 {
            lead.answered(AmendAnswer::Taken { spare: Some(3) });
        }
        assert_eq!(lead.steps(), 15);
        lead.answered(AmendAnswer::Taken { spare: Some(3) });
        assert_eq!(lead.steps(), 14);
        for _ in 0..200 {
            lead.answered(AmendAnswer::Taken { spare: Some(8) });
        }
        assert_eq!(lead.steps(), 3, "never below the configured lead");
        lead.answered(AmendAnswer::Late);
        for _ in 0..20 {
            lead.answered(AmendAnswer::Taken { spare: None });
        }
        assert_eq!(lead.steps(), 5, "a rig that does not say how early leaves it");
        // Started further ahead, it comes down to the base ten early ones a step.
        let mut started = Lead::starting_at(3, 5);
        assert_eq!(started.steps(), 5);
        for _ in 0..10 {
            started.answered(AmendAnswer::Taken { spare: Some(4) });
        }
        assert_eq!(started.steps(), 4);
        for _ in 0..30 {
            started.answered(AmendAnswer::Taken { spare: Some(4) });
        }
        assert_eq!(started.steps(), 3);
        assert_eq!(Lead::starting_at(3, 1).steps(), 3, "never below the base");
        // A configured lead above the cap is kept.
        let mut long = Lead::new(20);
        long.answered(AmendAnswer::Late);
        assert_eq!(long.steps(), 20);
    }
}
