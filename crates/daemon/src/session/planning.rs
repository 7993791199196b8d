//! When to plan: the end of the current (survey) mission, MAV_CMD_USER_1 addressed to us, or the
//! configured period; who asked (their COMMAND_ACK waits for the answer); and telling the ground
//! station what was decided.

use std::collections::BTreeMap;

use sightline_mavlink::dialect::{COMMAND_LONG_DATA, MavCmd, MavResult, MavSeverity};

use super::super::config::DaemonConfig;
use super::super::pipeline::{Decision, Input, Trigger};
use super::messages::{ack, status};
use super::{Actions, SessionStats};

/// The triggers' state.
#[derive(Debug)]
pub(super) struct Planning {
    next_request: u64,
    /// Planning requests from commands: request → who asked.
    askers: BTreeMap<u64, (u8, u8)>,
    /// A request is out and not answered yet.
    active: bool,
    next_period_us: u64,
}

impl Default for Planning {
    fn default() -> Self {
        Planning {
            next_request: 1,
            askers: BTreeMap::new(),
            active: false,
            next_period_us: u64::MAX,
        }
    }
}

/// What we need to know about the vehicle to accept a command.
pub(super) struct CommandContext {
    /// Our (sysid, compid).
    pub own: (u8, u8),
    /// The vehicle reported its origin.
    pub origin_known: bool,
}

impl Planning {
    /// A COMMAND_LONG from (`sys`, `comp`): MAV_CMD_USER_1 addressed to us plans now (or is
    /// refused, saying why); any other command to us is unsupported.
    pub(super) fn on_command(
        &mut self,
        from: (u8, u8),
        c: &COMMAND_LONG_DATA,
        ctx: CommandContext,
        cfg: &DaemonConfig,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        if (c.target_system, c.target_component) != ctx.own {
            return;
        }
        if c.command != MavCmd::MAV_CMD_USER_1 {
            a.send
                .push(ack(c.command, MavResult::MAV_RESULT_UNSUPPORTED, from));
            return;
        }
        let refuse = if !cfg.triggers.command {
            Some("planning on command is off")
        } else if !ctx.origin_known {
            Some("no origin yet")
        } else if self.active {
            Some("already planning")
        } else {
            None
        };
        if let Some(why) = refuse {
            a.send
                .push(ack(c.command, MavResult::MAV_RESULT_DENIED, from));
            a.send.push(status(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("sightline: {why}"),
            ));
            return;
        }
        let request = self.request(Trigger::Command, stats, a);
        self.askers.insert(request, from);
    }

    /// Asks the pipeline to plan.
    fn request(&mut self, trigger: Trigger, stats: &mut SessionStats, a: &mut Actions) -> u64 {
        let request = self.next_request;
        self.next_request += 1;
        self.active = true;
        stats.plan_requests += 1;
        tracing::info!(?trigger, request, "planning");
        a.inputs.push(Input::Plan { trigger, request });
        request
    }

    /// The survey (or someone else's mission) ended.
    pub(super) fn on_mission_end(
        &mut self,
        cfg: &DaemonConfig,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        if cfg.triggers.mission_end && !self.active {
            self.request(Trigger::MissionEnd, stats, a);
        }
    }

    /// The autopilot came up: the period starts counting (once).
    pub(super) fn on_link_up(&mut self, now_us: u64, cfg: &DaemonConfig) {
        if cfg.triggers.period_s > 0.0 && self.next_period_us == u64::MAX {
            self.next_period_us = now_us + (cfg.triggers.period_s * 1e6) as u64;
        }
    }

    /// The periodic trigger: plans when the period elapsed, the vehicle is armed and has an
    /// origin, and no plan is being made.
    pub(super) fn on_tick(
        &mut self,
        now_us: u64,
        ready: bool,
        cfg: &DaemonConfig,
        stats: &mut SessionStats,
        a: &mut Actions,
    ) {
        if cfg.triggers.period_s > 0.0 && now_us >= self.next_period_us {
            self.next_period_us = now_us + (cfg.triggers.period_s * 1e6) as u64;
            if ready && !self.active {
                self.request(Trigger::Period, stats, a);
            }
        }
    }

    /// A decision: its STATUSTEXT, and the ACK whoever asked waits for.
    pub(super) fn on_decision(&mut self, d: &Decision, a: &mut Actions) {
        self.active = false;
        tracing::info!("{}", d.status_text);
        a.send
            .push(status(MavSeverity::MAV_SEVERITY_INFO, &d.status_text));
        if let Some(to) = self.askers.remove(&d.request) {
            a.send.push(ack(
                MavCmd::MAV_CMD_USER_1,
                MavResult::MAV_RESULT_ACCEPTED,
                to,
            ));
        }
    }

    /// A refused request: why, and the ACK whoever asked waits for.
    pub(super) fn on_denied(&mut self, request: u64, reason: &str, a: &mut Actions) {
        self.active = false;
        let text = format!("sightline: cannot plan: {reason}");
        tracing::warn!("{text}");
        a.send
            .push(status(MavSeverity::MAV_SEVERITY_WARNING, &text));
        if let Some(to) = self.askers.remove(&request) {
            a.send.push(ack(
                MavCmd::MAV_CMD_USER_1,
                MavResult::MAV_RESULT_DENIED,
                to,
            ));
        }
    }
}
