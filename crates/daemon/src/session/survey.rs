//! The survey autostart: once the vehicle has an origin, upload the configured survey, switch
//! to GUIDED, arm, start it; at its end the planning trigger takes over.

use sightline_mavlink::dialect::MISSION_ITEM_INT_DATA;

/// Where the survey autostart is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Autostart {
    /// Not configured, or done.
    Off,
    /// Waiting for the origin and odometry, then uploads.
    Waiting,
    /// The survey is being uploaded.
    Uploading,
    /// GUIDED, arm and MISSION_START are queued.
    Starting,
    /// Flying the survey.
    Flying,
    /// Gave up (the reason was logged and sent).
    Failed,
}

/// The survey and its autostart.
#[derive(Debug)]
pub(super) struct Survey {
    items: Option<Vec<MISSION_ITEM_INT_DATA>>,
    autostart: Autostart,
}

impl Survey {
    /// The survey `items`, if any; flown by itself when `autostart`.
    pub(super) fn new(items: Option<Vec<MISSION_ITEM_INT_DATA>>, autostart: bool) -> Self {
        let autostart = if autostart && items.is_some() {
            Autostart::Waiting
        } else {
            Autostart::Off
        };
        Survey { items, autostart }
    }

    /// Where the autostart is.
    pub(super) fn autostart(&self) -> Autostart {
        self.autostart
    }

    /// Flies the survey again, `items` replacing the configured one when given; false when there
    /// is none.
    pub(super) fn restart(&mut self, items: Option<Vec<MISSION_ITEM_INT_DATA>>) -> bool {
        if let Some(items) = items {
            self.items = Some(items);
        }
        if self.items.is_none() {
            return false;
        }
        self.autostart = Autostart::Waiting;
        true
    }

    /// The survey to upload now: waiting, with an origin and no upload running.
    pub(super) fn due(
        &mut self,
        origin_known: bool,
        uploading: bool,
    ) -> Option<Vec<MISSION_ITEM_INT_DATA>> {
        if self.autostart != Autostart::Waiting || !origin_known || uploading {
            return None;
        }
        let items = self.items.clone()?;
        tracing::info!(items = items.len(), "uploading the survey");
        self.autostart = Autostart::Uploading;
        Some(items)
    }

    /// The vehicle accepted the survey: the start sequence follows.
    pub(super) fn on_accepted(&mut self) {
        self.autostart = Autostart::Starting;
    }

    /// The survey's upload failed for good.
    pub(super) fn on_upload_failed(&mut self) {
        self.autostart = Autostart::Failed;
    }

    /// A start command was refused or went unanswered: true when that ends the autostart (the
    /// rest of its sequence is to be dropped).
    pub(super) fn on_start_refused(&mut self) -> bool {
        let starting = self.autostart == Autostart::Starting;
        if starting {
            self.autostart = Autostart::Failed;
        }
        starting
    }

    /// MISSION_START was accepted.
    pub(super) fn on_started(&mut self) {
        if self.autostart == Autostart::Starting {
            self.autostart = Autostart::Flying;
        }
    }

    /// A mission other than our plan ended.
    pub(super) fn on_mission_end(&mut self) {
        if self.autostart == Autostart::Flying {
            self.autostart = Autostart::Off;
        }
    }
}
