//! An ordered container of variable values keyed by [`Key`].

use std::collections::BTreeMap;

use nalgebra::DVector;

use super::error::EstimationError;
use super::geometry::{Point2, Point3, Pose2, Pose3, UavPose};
use super::key::Key;
use super::manifold::Manifold;

/// One variable's value, of any of the supported manifold types.
#[derive(Clone, Debug, PartialEq)]
pub enum Variable {
    /// SE(2) pose.
    Pose2(Pose2),
    /// 2-D point.
    Point2(Point2),
    /// SE(3) pose.
    Pose3(Pose3),
    /// UAV keyframe pose: position and yaw, roll and pitch known.
    UavPose(UavPose),
    /// 3-D point.
    Point3(Point3),
}

/// A concrete variable type that can be stored in [`Values`].
pub trait VariableType: Manifold {
    /// Name used in error messages ("Pose3", ...).
    const NAME: &'static str;
    /// Wraps the value into a [`Variable`].
    fn into_variable(self) -> Variable;
    /// Borrows the value back out of a [`Variable`] if it has this type.
    fn from_variable(v: &Variable) -> Option<&Self>;
}

macro_rules! variable_type {
    ($t:ident) => {
        impl VariableType for $t {
            const NAME: &'static str = stringify!($t);
            fn into_variable(self) -> Variable {
                Variable::$t(self)
            }
            fn from_variable(v: &Variable) -> Option<&Self> {
                match v {
                    Variable::$t(x) => Some(x),
                    _ => None,
                }
            }
        }
    };
}
variable_type!(Pose2);
variable_type!(Point2);
variable_type!(Pose3);
variable_type!(UavPose);
variable_type!(Point3);

macro_rules! dispatch {
    ($v:expr, $x:ident => $body:expr) => {
        match $v {
            Variable::Pose2($x) => $body,
            Variable::Point2($x) => $body,
            Variable::Pose3($x) => $body,
            Variable::UavPose($x) => $body,
            Variable::Point3($x) => $body,
        }
    };
}

impl Variable {
    /// Tangent dimension of the held value.
    pub fn dim(&self) -> usize {
        dispatch!(self, x => dim_of(x))
    }

    /// Type name of the held value.
    pub fn type_name(&self) -> &'static str {
        dispatch!(self, x => name_of(x))
    }

    /// `self ⊕ delta`.
    pub fn retract(&self, delta: &[f64]) -> Variable {
        match self {
            Variable::Pose2(x) => Variable::Pose2(x.retract(delta)),
            Variable::Point2(x) => Variable::Point2(x.retract(delta)),
            Variable::Pose3(x) => Variable::Pose3(x.retract(delta)),
            Variable::UavPose(x) => Variable::UavPose(x.retract(delta)),
            Variable::Point3(x) => Variable::Point3(x.retract(delta)),
        }
    }

    /// `other ⊖ self`, or `None` when the two hold different types.
    pub fn local(&self, other: &Variable) -> Option<DVector<f64>> {
        match (self, other) {
            (Variable::Pose2(a), Variable::Pose2(b)) => Some(a.local(b)),
            (Variable::Point2(a), Variable::Point2(b)) => Some(a.local(b)),
            (Variable::Pose3(a), Variable::Pose3(b)) => Some(a.local(b)),
            (Variable::UavPose(a), Variable::UavPose(b)) => Some(a.local(b)),
            (Variable::Point3(a), Variable::Point3(b)) => Some(a.local(b)),
            _ => None,
        }
    }
}

fn dim_of<T: VariableType>(_: &T) -> usize {
    T::DIM
}

fn name_of<T: VariableType>(_: &T) -> &'static str {
    T::NAME
}

/// Values of a set of variables, iterated in key order.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Values {
    map: BTreeMap<Key, Variable>,
}

impl Values {
    /// An empty container.
    pub fn new() -> Self {
        Self::default()
    }

    /// Inserts or replaces the value of `key`.
    pub fn insert<T: VariableType>(&mut self, key: Key, value: T) {
        self.map.insert(key, value.into_variable());
    }

    /// Inserts or replaces an untyped value.
    pub fn insert_variable(&mut self, key: Key, value: Variable) {
        self.map.insert(key, value);
    }

    /// The value of `key` as type `T`.
    pub fn get<T: VariableType>(&self, key: Key) -> Result<&T, EstimationError> {
        let v = self.map.get(&key).ok_or(EstimationError::MissingKey(key))?;
        T::from_variable(v).ok_or(EstimationError::WrongType {
            key,
            expected: T::NAME,
            found: v.type_name(),
        })
    }

    /// The untyped value of `key`, if present.
    pub fn variable(&self, key: Key) -> Option<&Variable> {
        self.map.get(&key)
    }

    /// Whether `key` has a value.
    pub fn contains(&self, key: Key) -> bool {
        self.map.contains_key(&key)
    }

    /// Number of variables.
    pub fn len(&self) -> usize {
        self.map.len()
    }

    /// Whether there are no variables.
    pub fn is_empty(&self) -> bool {
        self.map.is_empty()
    }

    /// Keys in order.
    pub fn keys(&self) -> impl Iterator<Item = Key> + '_ {
        self.map.keys().copied()
    }

    /// (key, value) pairs in key order.
    pub fn iter(&self) -> impl Iterator<Item = (Key, &Variable)> + '_ {
        self.map.iter().map(|(k, v)| (*k, v))
    }

    /// Mutable access to a value (used by solvers to retract in place).
    pub fn variable_mut(&mut self, key: Key) -> Option<&mut Variable> {
        self.map.get_mut(&key)
    }

    /// Removes a variable, returning its value.
    pub fn remove(&mut self, key: Key) -> Option<Variable> {
        self.map.remove(&key)
    }

    /// Sum of tangent dimensions over all variables.
    pub fn total_dim(&self) -> usize {
        self.map.values().map(Variable::dim).sum()
    }
}
