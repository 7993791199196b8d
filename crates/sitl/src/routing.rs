//! MAVLink routing between the vehicle's links, as ArduPilot's `GCS_MAVLink/MAVLink_routing.cpp`
//! does it: every received frame teaches the table which channel its sender is on; a frame is
//! handled by the vehicle when it is addressed to it (or to nobody, or to a component never
//! seen), and forwarded to every *other* channel where its target was seen (broadcasts: to every
//! other channel). Pure: channels are plain indexes, nothing here sends.

use std::collections::BTreeMap;

/// ArduPilot keeps 20 routes (`MAVLINK_MAX_ROUTES`); the oldest learned one makes room.
pub const MAX_ROUTES: usize = 20;

/// What to do with one received frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RouteDecision {
    /// The vehicle (the autopilot or one of its own components) processes it.
    pub handle_locally: bool,
    /// Channels to forward the frame to (never the one it came on).
    pub forward_to: Vec<usize>,
}

/// The route table: (sysid, compid) → the channel it was last heard on.
#[derive(Clone, Debug, Default)]
pub struct RouteTable {
    own_sysid: u8,
    own_compids: Vec<u8>,
    routes: BTreeMap<(u8, u8), Route>,
    counter: u64,
}

#[derive(Clone, Copy, Debug)]
struct Route {
    channel: usize,
    learned: u64,
}

impl RouteTable {
    /// A table for a vehicle with system id `own_sysid` whose own components are `own_compids`
    /// (the autopilot and the camera): frames claiming to be from them are never learned.
    pub fn new(own_sysid: u8, own_compids: &[u8]) -> Self {
        Self {
            own_sysid,
            own_compids: own_compids.to_vec(),
            routes: BTreeMap::new(),
            counter: 0,
        }
    }

    /// Learns that (sysid, compid) talks on `channel`.
    pub fn learn(&mut self, sysid: u8, compid: u8, channel: usize) {
        if sysid == self.own_sysid && self.own_compids.contains(&compid) {
            // Our own frames echoed back by a loop: learning them would route to the loop.
            return;
        }
        self.counter += 1;
        if !self.routes.contains_key(&(sysid, compid))
            && self.routes.len() >= MAX_ROUTES
            && let Some(oldest) = self
                .routes
                .iter()
                .min_by_key(|(k, r)| (r.learned, **k))
                .map(|(k, _)| *k)
        {
            self.routes.remove(&oldest);
        }
        self.routes.insert(
            (sysid, compid),
            Route {
                channel,
                learned: self.counter,
            },
        );
    }

    /// Forgets every route through `channel` (its peer is gone).
    pub fn forget_channel(&mut self, channel: usize) {
        self.routes.retain(|_, r| r.channel != channel);
    }

    /// The channel where (sysid, compid) was last heard.
    pub fn channel_of(&self, sysid: u8, compid: u8) -> Option<usize> {
        self.routes.get(&(sysid, compid)).map(|r| r.channel)
    }

    /// Number of routes known.
    pub fn len(&self) -> usize {
        self.routes.len()
    }

    /// Whether no route is known.
    pub fn is_empty(&self) -> bool {
        self.routes.is_empty()
    }

    /// Decides what to do with a frame from `from_channel` addressed to `target` (None: the
    /// message has no target fields), given every open channel.
    pub fn decide(
        &self,
        from_channel: usize,
        target: Option<(u8, Option<u8>)>,
        channels: &[usize],
    ) -> RouteDecision {
        let others = channels.iter().copied().filter(|c| *c != from_channel);
        match target {
            None | Some((0, _)) => RouteDecision {
                handle_locally: true,
                forward_to: others.collect(),
            },
            Some((sys, comp)) if sys == self.own_sysid => {
                let comp = comp.unwrap_or(0);
                if comp == 0 {
                    // To every component of our system: us, and the links our components are on.
                    let forward_to = others
                        .filter(|c| {
                            self.routes
                                .iter()
                                .any(|(k, r)| k.0 == sys && r.channel == *c)
                        })
                        .collect();
                    return RouteDecision {
                        handle_locally: true,
                        forward_to,
                    };
                }
                if self.own_compids.contains(&comp) {
                    return RouteDecision {
                        handle_locally: true,
                        forward_to: Vec::new(),
                    };
                }
                match self.channel_of(sys, comp) {
                    Some(c) if c != from_channel && channels.contains(&c) => RouteDecision {
                        handle_locally: false,
                        forward_to: vec![c],
                    },
                    Some(_) => RouteDecision {
                        handle_locally: false,
                        forward_to: Vec::new(),
                    },
                    // Addressed to a component nobody has heard: ArduPilot processes it itself.
                    None => RouteDecision {
                        handle_locally: true,
                        forward_to: Vec::new(),
                    },
                }
            }
            Some((sys, _)) => {
                // Another system: every other channel where that system was seen.
                let mut forward_to: Vec<usize> = others
                    .filter(|c| {
                        self.routes
                            .iter()
                            .any(|(k, r)| k.0 == sys && r.channel == *c)
                    })
                    .collect();
                forward_to.dedup();
                RouteDecision {
                    handle_locally: false,
                    forward_to,
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const GCS: usize = 0;
    const COMPANION: usize = 1;
    const SCRIPT: usize = 2;
    const ALL: [usize; 3] = [GCS, COMPANION, SCRIPT];

    fn table() -> RouteTable {
        let mut t = RouteTable::new(1, &[1, 100]);
        t.learn(255, 190, GCS);
        t.learn(1, 195, COMPANION);
        t
    }

    #[test]
    fn broadcasts_go_everywhere_else_and_to_us() {
        let d = table().decide(COMPANION, None, &ALL);
        assert_eq!(
            d,
            RouteDecision {
                handle_locally: true,
                forward_to: vec![GCS, SCRIPT]
            }
        );
        let d = table().decide(GCS, Some((0, Some(0))), &ALL);
        assert_eq!(d.forward_to, vec![COMPANION, SCRIPT]);
        assert!(d.handle_locally);
    }

    #[test]
    fn a_command_to_the_companion_reaches_only_its_link() {
        let d = table().decide(GCS, Some((1, Some(195))), &ALL);
        assert_eq!(
            d,
            RouteDecision {
                handle_locally: false,
                forward_to: vec![COMPANION]
            }
        );
    }

    #[test]
    fn frames_for_the_autopilot_or_camera_stay_here() {
        for comp in [1, 100] {
            let d = table().decide(GCS, Some((1, Some(comp))), &ALL);
            assert!(d.handle_locally && d.forward_to.is_empty(), "{comp}: {d:?}");
        }
    }

    #[test]
    fn an_unseen_component_of_ours_is_handled_here_not_flooded() {
        let d = table().decide(GCS, Some((1, Some(154))), &ALL);
        assert!(d.handle_locally && d.forward_to.is_empty());
    }

    #[test]
    fn our_system_with_component_zero_reaches_links_of_our_components() {
        let d = table().decide(GCS, Some((1, Some(0))), &ALL);
        assert!(d.handle_locally);
        assert_eq!(d.forward_to, vec![COMPANION]);
    }

    #[test]
    fn other_systems_go_where_they_were_seen_only() {
        let d = table().decide(COMPANION, Some((255, Some(190))), &ALL);
        assert_eq!(
            d,
            RouteDecision {
                handle_locally: false,
                forward_to: vec![GCS]
            }
        );
        let d = table().decide(COMPANION, Some((42, Some(1))), &ALL);
        assert!(!d.handle_locally && d.forward_to.is_empty());
    }

    #[test]
    fn never_back_where_it_came_from_and_own_ids_never_learned() {
        let mut t = table();
        t.learn(1, 1, SCRIPT);
        assert_eq!(t.channel_of(1, 1), None);
        let d = t.decide(COMPANION, Some((1, Some(195))), &ALL);
        assert!(d.forward_to.is_empty());
    }

    #[test]
    fn the_table_is_bounded_and_forgets_the_oldest() {
        let mut t = table();
        for s in 0..MAX_ROUTES as u8 {
            t.learn(10 + s, 1, SCRIPT);
        }
        assert_eq!(t.len(), MAX_ROUTES);
        assert_eq!(t.channel_of(255, 190), None, "the oldest route made room");
        assert_eq!(t.channel_of(10 + MAX_ROUTES as u8 - 1, 1), Some(SCRIPT));
        t.forget_channel(SCRIPT);
        assert!(t.channel_of(10, 1).is_none());
    }
}
