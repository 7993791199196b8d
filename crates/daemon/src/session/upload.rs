//! Mission uploads: one at a time through `sightline-mavlink`'s uploader (item requests, resends,
//! time-outs), a newer one superseding it, the whole upload tried again after a failure the
//! vehicle did not ask for, and held while the link is down.

use sightline_mavlink::adapter::{GeodeticOrigin, mission_items};
use sightline_mavlink::dialect::{
    DialectMessage, MISSION_ITEM_INT_DATA, MavMessage, MavMissionType, MavSeverity,
};
use sightline_mavlink::mission::{MissionUploader, Sender, UploadResult, UploaderConfig};

use super::super::config::UploadConfig;
use super::super::pipeline::{Input, Upload};
use super::messages::{AUTOPILOT_COMPID, status};
use super::progress::MissionKind;
use super::{Actions, SessionStats};

/// Whole attempts at one upload whose transfer failed without the vehicle refusing it (no
/// answer, cancelled by the vehicle, a protocol slip such as a stale ACK).
const UPLOAD_ATTEMPTS: u32 = 3;
/// The wait before the next whole attempt (µs).
const UPLOAD_RETRY_DELAY_US: u64 = 2_000_000;

/// A mission to upload: its items (home first), whose it is, and the plan index of its first
/// waypoint (0 unless it re-uploads the rest of a plan).
#[derive(Debug)]
struct Mission {
    items: Vec<MISSION_ITEM_INT_DATA>,
    kind: MissionKind,
    first: usize,
}

struct Active {
    uploader: MissionUploader,
    mission: Mission,
    /// Counted in `uploads_retried` already.
    retried: bool,
    /// Whole attempts at this upload so far (1 = the first).
    attempt: u32,
}

/// An upload waiting for its next whole attempt.
struct Retry {
    mission: Mission,
    attempt: u32,
    due_us: u64,
}

/// How an upload ended for good.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Finished {
    /// The vehicle holds `kind` now: `count` items, under mission `id` when its ACK named one.
    Accepted {
        /// Whose mission.
        kind: MissionKind,
        /// Items, home included.
        count: u16,
        /// The ACK's opaque mission id (`None` for 0).
        id: Option<u32>,
    },
    /// Failed (the warning is sent); the vehicle keeps what it had.
    Failed {
        /// Whose mission it was.
        kind: MissionKind,
    },
}

/// The uploads' state.
pub(super) struct Uploads {
    /// The mission protocol's time-out per step (s) and retries per step.
    timeout_s: f64,
    retries: u32,
    active: Option<Active>,
    /// Waits for the link to come back.
    queued: Option<Mission>,
    retry: Option<Retry>,
    /// The opaque id in the vehicle's last MISSION_ACK.
    ack_opaque_id: u32,
}

/// Who talks to whom for an upload: us and the autopilot, once it is heard and the link is up.
#[derive(Clone, Copy, Debug)]
pub(super) struct Peers {
    /// Our ids.
    pub own: Sender,
    /// The autopilot.
    pub target: Sender,
}

impl Peers {
    /// The peers for the autopilot `sysid` and our `compid`.
    pub(super) fn new(sysid: u8, compid: u8) -> Self {
        Peers {
            own: Sender::new(sysid, compid),
            target: Sender::new(sysid, AUTOPILOT_COMPID),
        }
    }
}

impl Uploads {
    /// No upload yet, the protocol configured by `cfg`.
    pub(super) fn new(cfg: &UploadConfig) -> Self {
        Uploads {
            timeout_s: cfg.timeout_s,
            retries: cfg.retries,
            active: None,
            queued: None,
            retry: None,
            ack_opaque_id: 0,
        }
    }

    /// Whether an upload runs.
    pub(super) fn busy(&self) -> bool {
        self.active.is_some()
    }

    /// A plan upload from the pipeline: its waypoints (odometry frame) to mission items through
    /// the vehicle's origin.
    pub(super) fn on_plan(
        &mut self,
        u: &Upload,
        origin: Option<GeodeticOrigin>,
        peers: Option<Peers>,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        let refused = Input::UploadDone {
            revision: u.revision,
            ok: false,
        };
        let Some(origin) = origin else {
            a.inputs.push(refused);
            a.send.push(status(
                MavSeverity::MAV_SEVERITY_WARNING,
                "sightline: no origin, plan not uploaded",
            ));
            return;
        };
        match mission_items(&u.waypoints, &origin) {
            Ok(items) => {
                if u.first > 0 {
                    stats.reuploads += 1;
                }
                tracing::info!(revision = u.revision, first = u.first, reason = ?u.reason, items = items.len(), "uploading the plan");
                let mission = Mission {
                    items,
                    kind: MissionKind::Plan(u.revision),
                    first: u.first,
                };
                self.start(mission, 1, peers, now_us, stats, a);
            }
            Err(e) => {
                tracing::error!(error = %e, "plan not convertible to mission items");
                a.inputs.push(refused);
            }
        }
    }

    /// Uploads `items` as `kind` (superseding a running upload), or holds them until the link
    /// is up (`peers` is `None` while it is down).
    pub(super) fn start_new(
        &mut self,
        items: Vec<MISSION_ITEM_INT_DATA>,
        kind: MissionKind,
        peers: Option<Peers>,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        let mission = Mission {
            items,
            kind,
            first: 0,
        };
        self.start(mission, 1, peers, now_us, stats, a);
    }

    fn start(
        &mut self,
        mission: Mission,
        attempt: u32,
        peers: Option<Peers>,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        let Some(peers) = peers else {
            self.queued = Some(mission);
            return;
        };
        // A pending retry of another plan is abandoned: the pipeline hears it failed.
        if let Some(old) = self.retry.take()
            && let MissionKind::Plan(revision) = old.mission.kind
            && old.mission.kind != mission.kind
        {
            a.inputs.push(Input::UploadDone {
                revision,
                ok: false,
            });
        }
        if let Some(mut old) = self.active.take() {
            // A newer upload supersedes the running one.
            a.send.extend(old.uploader.cancel());
            if let MissionKind::Plan(revision) = old.mission.kind {
                a.inputs.push(Input::UploadDone {
                    revision,
                    ok: false,
                });
            }
        }
        let config = UploaderConfig {
            own: peers.own,
            target: peers.target,
            timeout_s: self.timeout_s,
            retries: self.retries,
        };
        match MissionUploader::new(
            config,
            MavMissionType::MAV_MISSION_TYPE_MISSION,
            mission.items.clone(),
        ) {
            Ok(mut uploader) => {
                stats.uploads_attempted += 1;
                a.send.extend(uploader.start(now_us as f64 * 1e-6));
                self.active = Some(Active {
                    uploader,
                    mission,
                    retried: false,
                    attempt,
                });
            }
            Err(e) => tracing::error!(error = %e, "cannot upload"),
        }
    }

    /// The link came back: the held upload starts (whole).
    pub(super) fn on_link_up(
        &mut self,
        peers: Peers,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        if let Some(mission) = self.queued.take() {
            self.start(mission, 1, Some(peers), now_us, stats, a);
        }
    }

    /// The link was lost: the running upload is dropped, to restart whole once it is back.
    pub(super) fn on_link_lost(&mut self) {
        if let Some(mut up) = self.active.take() {
            let _ = up.uploader.cancel();
            self.queued = Some(up.mission);
        }
    }

    /// A mission message from the vehicle (MISSION_REQUEST(_INT), MISSION_ACK).
    pub(super) fn on_message(
        &mut self,
        from: Sender,
        msg: &MavMessage,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) -> Option<Finished> {
        // ArduPilot requests items with the deprecated MISSION_REQUEST (#40).
        #[allow(deprecated)]
        let for_uploader = matches!(
            msg,
            MavMessage::MISSION_REQUEST(_)
                | MavMessage::MISSION_REQUEST_INT(_)
                | MavMessage::MISSION_ACK(_)
        );
        if let MavMessage::MISSION_ACK(ack) = msg {
            self.ack_opaque_id = ack.opaque_id;
        }
        if !for_uploader || self.active.is_none() {
            return None;
        }
        let m: DialectMessage = msg.clone().into();
        self.step(stats, a, |u| u.on_message(from, &m, now_us as f64 * 1e-6));
        self.finish(now_us, stats, a)
    }

    /// Time: the next whole attempt when due, then the running upload's resends and time-outs.
    pub(super) fn on_tick(
        &mut self,
        peers: Peers,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) -> Option<Finished> {
        if self.active.is_none()
            && self.retry.as_ref().is_some_and(|r| now_us >= r.due_us)
            && let Some(r) = self.retry.take()
        {
            self.start(r.mission, r.attempt, Some(peers), now_us, stats, a);
        }
        self.active.as_ref()?;
        self.step(stats, a, |u| u.on_tick(now_us as f64 * 1e-6));
        self.finish(now_us, stats, a)
    }

    /// Runs `f` on the uploader, sending what it sends and counting its resends.
    fn step(
        &mut self,
        stats: &mut SessionStats,
        a: &mut Actions,
        f: impl FnOnce(&mut MissionUploader) -> Vec<DialectMessage>,
    ) {
        let Some(up) = &mut self.active else {
            return;
        };
        let before = up.uploader.resends() + up.uploader.rerequests();
        a.send.extend(f(&mut up.uploader));
        let resent = u64::from(up.uploader.resends() + up.uploader.rerequests() - before);
        stats.upload_resends += resent;
        if resent > 0 && !up.retried {
            up.retried = true;
            stats.uploads_retried += 1;
        }
    }

    /// When the running upload has a result: tries it again later, or ends it.
    fn finish(
        &mut self,
        now_us: u64,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) -> Option<Finished> {
        let result = self.active.as_ref()?.uploader.result().cloned()?;
        let up = self.active.take()?;
        let ok = result == UploadResult::Success;
        let transient = matches!(
            result,
            UploadResult::Timeout
                | UploadResult::CancelledByVehicle
                | UploadResult::ProtocolError(_)
        );
        if !ok && transient && up.attempt < UPLOAD_ATTEMPTS {
            // The vehicle did not refuse it: the whole upload again, a little later.
            stats.uploads_failed += 1;
            tracing::warn!(
                kind = ?up.mission.kind,
                attempt = up.attempt,
                "upload failed ({result:?}): trying again"
            );
            self.retry = Some(Retry {
                mission: up.mission,
                attempt: up.attempt + 1,
                due_us: now_us + UPLOAD_RETRY_DELAY_US,
            });
            return None;
        }
        let kind = up.mission.kind;
        if let MissionKind::Plan(revision) = kind {
            a.inputs.push(Input::UploadDone { revision, ok });
        }
        if !ok {
            stats.uploads_failed += 1;
            let text = format!("sightline: upload failed ({result:?}), plan kept");
            tracing::warn!("{text}");
            a.send
                .push(status(MavSeverity::MAV_SEVERITY_WARNING, &text));
            return Some(Finished::Failed { kind });
        }
        stats.uploads_completed += 1;
        tracing::info!(kind = ?kind, first = up.mission.first, "mission accepted");
        Some(Finished::Accepted {
            kind,
            count: up.mission.items.len() as u16,
            id: (self.ack_opaque_id != 0).then_some(self.ack_opaque_id),
        })
    }
}
