//! Whose mission the vehicle holds and how far it flew it (MISSION_CURRENT,
//! MISSION_ITEM_REACHED): when it ends, and which item of our plan it flies towards.

use sightline_mavlink::dialect::{MISSION_CURRENT_DATA, MISSION_ITEM_REACHED_DATA, MissionState};

/// Whose mission the vehicle holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MissionKind {
    /// Someone else's (a ground station's survey).
    External,
    /// Our survey.
    Survey,
    /// Our plan, upload `revision`.
    Plan(u64),
}

/// What a MISSION_CURRENT said.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) struct Current {
    /// The mission was flown to its end.
    pub ended: bool,
    /// Our plan's upload the vehicle flies, if it flies ours.
    pub plan: Option<u64>,
}

/// The mission's progress.
#[derive(Debug, Default)]
pub(super) struct Progress {
    kind: Option<MissionKind>,
    /// The mission id the vehicle reports for it (0 in the ACK: none).
    id: Option<u32>,
    /// MISSION_CURRENT's `total` (items excluding home).
    total: u16,
    /// Item count of our own last accepted upload (home included).
    count: Option<u16>,
    /// The current mission's end was handled.
    ended: bool,
    /// The current mission was seen active (a COMPLETE before that is the previous one's).
    started: bool,
}

impl Progress {
    /// Whose mission the vehicle holds.
    pub(super) fn kind(&self) -> Option<MissionKind> {
        self.kind
    }

    /// Our upload was accepted: the vehicle holds `kind` now, `count` items, under `id`.
    pub(super) fn on_accepted(&mut self, kind: MissionKind, count: u16, id: Option<u32>) {
        self.kind = Some(kind);
        self.id = id;
        self.total = 0;
        self.count = Some(count);
        self.ended = false;
        self.started = false;
    }

    /// MISSION_CURRENT; `uploading` while our upload runs (its mission id is not known yet).
    pub(super) fn on_current(&mut self, mc: &MISSION_CURRENT_DATA, uploading: bool) -> Current {
        self.total = mc.total;
        // A mission id other than the one our upload's ACK announced: someone else's.
        if mc.mission_id != 0 && !uploading {
            match (self.kind, self.id) {
                (Some(MissionKind::Survey | MissionKind::Plan(_)), None) => {}
                (_, Some(id)) if id == mc.mission_id => {}
                (_, None) => self.id = Some(mc.mission_id),
                (_, Some(_)) => {
                    self.kind = Some(MissionKind::External);
                    self.id = Some(mc.mission_id);
                    self.count = None;
                    self.ended = false;
                    self.started = false;
                }
            }
        }
        if mc.mission_state == MissionState::MISSION_STATE_ACTIVE {
            self.started = true;
        }
        let ended = self.started && mc.mission_state == MissionState::MISSION_STATE_COMPLETE;
        let plan = match self.kind {
            Some(MissionKind::Plan(revision)) => Some(revision),
            _ => None,
        };
        Current { ended, plan }
    }

    /// MISSION_ITEM_REACHED: true when it is the last item.
    pub(super) fn on_item_reached(&mut self, r: &MISSION_ITEM_REACHED_DATA) -> bool {
        self.started = true;
        self.last_item().is_some_and(|last| r.seq >= last)
    }

    /// Marks the mission's end handled; false when it was already.
    pub(super) fn take_end(&mut self) -> bool {
        !std::mem::replace(&mut self.ended, true)
    }

    /// The last item's sequence number: ours from our upload; otherwise MISSION_CURRENT's
    /// `total`, which by the spec excludes home, so the last item has `seq == total`.
    fn last_item(&self) -> Option<u16> {
        match (self.kind, self.count) {
            (Some(MissionKind::Survey | MissionKind::Plan(_)), Some(n)) => {
                Some(n.saturating_sub(1))
            }
            _ if self.total > 0 => Some(self.total),
            _ => None,
        }
    }
}
