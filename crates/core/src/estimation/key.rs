//! Typed variable keys, ordered so that every container iterates deterministically.

use std::fmt;

/// What kind of variable a key names. The order of the variants is part of the key's ordering.
#[derive(
    Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Debug, serde::Serialize, serde::Deserialize,
)]
pub enum KeyKind {
    /// A pose (Pose2, Pose3 or the UAV keyframe pose).
    Pose,
    /// A landmark (Point2 or Point3).
    Landmark,
}

/// A variable's name: a kind and an index, like GTSAM's `Symbol('x', i)` / `Symbol('l', j)`.
///
/// Keys order by kind first, then index; `Values` and every map keyed by `Key` iterate in that
/// order, which makes variable orderings reproducible.
#[derive(
    Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Debug, serde::Serialize, serde::Deserialize,
)]
pub struct Key {
    /// Kind of variable.
    pub kind: KeyKind,
    /// Index within the kind (g2o vertex id, keyframe number, landmark id).
    pub index: u64,
}

impl Key {
    /// The key of pose `index` (`x<index>`).
    pub const fn pose(index: u64) -> Self {
        Key {
            kind: KeyKind::Pose,
            index,
        }
    }

    /// The key of landmark `index` (`l<index>`).
    pub const fn landmark(index: u64) -> Self {
        Key {
            kind: KeyKind::Landmark,
            index,
        }
    }

    /// Whether this key names a pose.
    pub const fn is_pose(&self) -> bool {
        matches!(self.kind, KeyKind::Pose)
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.kind {
            KeyKind::Pose => write!(f, "x{}", self.index),
            KeyKind::Landmark => write!(f, "l{}", self.index),
        }
    }
}

impl std::str::FromStr for Key {
    type Err = String;

    /// Parses `x12`, `l3`, or a bare number (a pose, as g2o files and GTSAM's references name them).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let s = s.trim();
        let (kind, digits) = match s.as_bytes().first() {
            Some(b'x') | Some(b'X') => (KeyKind::Pose, &s[1..]),
            Some(b'l') | Some(b'L') => (KeyKind::Landmark, &s[1..]),
            _ => (KeyKind::Pose, s),
        };
        digits
            .parse::<u64>()
            .map(|index| Key { kind, index })
            .map_err(|_| format!("invalid key {s:?}: expected x<N>, l<N> or <N>"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_order_by_kind_then_index_and_round_trip_through_text() {
        let mut keys = vec![Key::landmark(0), Key::pose(10), Key::pose(2)];
        keys.sort();
        assert_eq!(keys, vec![Key::pose(2), Key::pose(10), Key::landmark(0)]);
        for k in keys {
            assert_eq!(k.to_string().parse::<Key>().unwrap(), k);
        }
        assert_eq!("94".parse::<Key>().unwrap(), Key::pose(94));
        assert!("q1".parse::<Key>().is_err());
    }
}
