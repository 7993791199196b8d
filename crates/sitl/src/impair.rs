//! Link impairment for tests: loss, duplication, reordering, delay with jitter and corruption,
//! applied to datagrams (one frame each) in one direction, seeded so a run repeats exactly. Pure:
//! time comes in as seconds on any clock, nothing is sent here.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What one direction of a link does to datagrams.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ImpairParams {
    /// Probability that a datagram is lost.
    pub loss: f64,
    /// Probability that a datagram arrives twice.
    pub duplicate: f64,
    /// Probability that a datagram is held back behind later ones (by 2–5 delay means, at least
    /// 20 ms).
    pub reorder: f64,
    /// Mean one-way delay (s).
    pub delay_s: f64,
    /// Uniform jitter added to the delay, ± this (s).
    pub jitter_s: f64,
    /// Probability that one byte of a datagram is flipped.
    pub corrupt: f64,
}

impl ImpairParams {
    /// Whether any impairment is configured.
    pub fn is_active(&self) -> bool {
        self.loss > 0.0
            || self.duplicate > 0.0
            || self.reorder > 0.0
            || self.delay_s > 0.0
            || self.jitter_s > 0.0
            || self.corrupt > 0.0
    }

    /// Checks the ranges; the message names the option.
    pub fn validate(&self) -> Result<(), String> {
        for (name, p) in [
            ("--link-loss", self.loss),
            ("--link-duplicate", self.duplicate),
            ("--link-reorder", self.reorder),
            ("--link-corrupt", self.corrupt),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(format!("{name} {p} must lie in [0, 1]"));
            }
        }
        if !(self.delay_s.is_finite() && (0.0..=10.0).contains(&self.delay_s)) {
            return Err(format!(
                "--link-delay-ms {} must lie in [0, 10000]",
                self.delay_s * 1e3
            ));
        }
        if !(self.jitter_s.is_finite() && (0.0..=10.0).contains(&self.jitter_s)) {
            return Err(format!(
                "--link-delay-ms jitter {} must lie in [0, 10000]",
                self.jitter_s * 1e3
            ));
        }
        Ok(())
    }
}

/// One direction's impairment with its own random stream and a queue of delayed datagrams.
#[derive(Debug)]
pub struct Impairer<T> {
    params: ImpairParams,
    rng: ChaCha8Rng,
    /// (release time in ns, arrival counter) → datagram.
    queue: BTreeMap<(u64, u64), T>,
    counter: u64,
    /// Datagrams dropped so far.
    pub lost: u64,
    /// Datagrams corrupted so far.
    pub corrupted: u64,
    /// Blackout: until this time (s) every datagram is lost.
    blackout_until_s: f64,
}

/// Something an [`Impairer`] can carry: bytes to corrupt.
pub trait Datagram: Clone {
    /// The bytes (for corruption).
    fn bytes_mut(&mut self) -> &mut [u8];
}

impl Datagram for Vec<u8> {
    fn bytes_mut(&mut self) -> &mut [u8] {
        self
    }
}

impl<A: Clone> Datagram for (A, Vec<u8>) {
    fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.1
    }
}

impl<T: Datagram> Impairer<T> {
    /// An impairer with `params`, its random stream from `seed`.
    pub fn new(params: ImpairParams, seed: u64) -> Self {
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            queue: BTreeMap::new(),
            counter: 0,
            lost: 0,
            corrupted: 0,
            blackout_until_s: f64::NEG_INFINITY,
        }
    }

    /// Whether it does anything (if not, callers can bypass it).
    pub fn is_active(&self) -> bool {
        self.params.is_active() || self.blackout_until_s.is_finite()
    }

    /// Loses everything until `until_s` (a link cut).
    pub fn blackout_until(&mut self, until_s: f64) {
        self.blackout_until_s = until_s;
    }

    /// Offers one datagram at `now_s`; it is queued (possibly twice, possibly corrupted) or lost.
    pub fn push(&mut self, mut d: T, now_s: f64) {
        let p = self.params;
        if now_s < self.blackout_until_s || self.rng.random::<f64>() < p.loss {
            self.lost += 1;
            return;
        }
        if p.corrupt > 0.0 && self.rng.random::<f64>() < p.corrupt {
            let b = d.bytes_mut();
            if !b.is_empty() {
                let i = self.rng.random_range(0..b.len());
                b[i] ^= 1 << self.rng.random_range(0..8);
                self.corrupted += 1;
            }
        }
        let copies = if self.rng.random::<f64>() < p.duplicate {
            2
        } else {
            1
        };
        for _ in 0..copies {
            let mut delay = p.delay_s;
            if p.jitter_s > 0.0 {
                delay += self.rng.random_range(-p.jitter_s..=p.jitter_s);
            }
            if p.reorder > 0.0 && self.rng.random::<f64>() < p.reorder {
                delay += (p.delay_s * self.rng.random_range(2.0..5.0)).max(0.02);
            }
            let at_ns = ((now_s + delay.max(0.0)) * 1e9) as u64;
            self.counter += 1;
            self.queue.insert((at_ns, self.counter), d.clone());
        }
    }

    /// Datagrams due at `now_s`, in release order.
    pub fn pop_due(&mut self, now_s: f64) -> Vec<T> {
        let now_ns = (now_s * 1e9) as u64;
        let mut out = Vec::new();
        while let Some(entry) = self.queue.first_entry() {
            if entry.key().0 > now_ns {
                break;
            }
            out.push(entry.remove());
        }
        out
    }

    /// When the next queued datagram is due (s), if any.
    pub fn next_due_s(&self) -> Option<f64> {
        self.queue.keys().next().map(|(ns, _)| *ns as f64 * 1e-9)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(params: ImpairParams, seed: u64, n: usize) -> Vec<Vec<u8>> {
        let mut imp = Impairer::new(params, seed);
        for i in 0..n {
            imp.push(vec![i as u8, 0, 0, 0], i as f64 * 0.001);
        }
        imp.pop_due(1e6)
    }

    #[test]
    fn loss_is_near_its_rate_and_seeded() {
        let p = ImpairParams {
            loss: 0.3,
            ..Default::default()
        };
        let a = run(p, 7, 10_000);
        let kept = a.len() as f64 / 10_000.0;
        assert!((kept - 0.7).abs() < 0.02, "{kept}");
        assert_eq!(a, run(p, 7, 10_000), "same seed, same losses");
        assert_ne!(a, run(p, 8, 10_000));
    }

    #[test]
    fn duplicates_reorders_and_corruption_happen() {
        let p = ImpairParams {
            duplicate: 0.2,
            reorder: 0.2,
            corrupt: 0.1,
            delay_s: 0.01,
            ..Default::default()
        };
        let out = run(p, 3, 2_000);
        assert!(out.len() > 2_300 && out.len() < 2_500, "{}", out.len());
        let first: Vec<u8> = out.iter().map(|d| d[0]).collect();
        assert!(first.windows(2).any(|w| w[1] < w[0]), "something reordered");
        let corrupted = out.iter().filter(|d| d[1..] != [0, 0, 0]).count();
        assert!(corrupted > 0);
    }

    #[test]
    fn delay_holds_datagrams_until_due_and_blackout_loses_all() {
        let p = ImpairParams {
            delay_s: 0.1,
            ..Default::default()
        };
        let mut imp = Impairer::new(p, 1);
        imp.push(vec![1], 0.0);
        assert!(imp.pop_due(0.05).is_empty());
        assert_eq!(imp.next_due_s(), Some(0.1));
        assert_eq!(imp.pop_due(0.1), vec![vec![1]]);
        imp.blackout_until(5.0);
        imp.push(vec![2], 1.0);
        assert!(imp.pop_due(100.0).is_empty());
        assert_eq!(imp.lost, 1);
    }
}
