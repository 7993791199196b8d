//! What the keyframer and the mapper take from the vehicle: ODOMETRY (or LOCAL_POSITION_NED with
//! the latest ATTITUDE, where ODOMETRY is not streamed) and LANDMARK_OBSERVATION, converted by the
//! adapter into pipeline inputs.

use sightline_mavlink::adapter::{
    AdapterError, detection_from_mavlink, odometry_from_local_position, odometry_from_mavlink,
};
use sightline_mavlink::dialect::{
    ATTITUDE_DATA, LANDMARK_OBSERVATION_DATA, LOCAL_POSITION_NED_DATA, ODOMETRY_DATA,
};

use super::super::pipeline::Input;

/// The fallback's state: the latest good ATTITUDE, which each LOCAL_POSITION_NED is paired with.
#[derive(Debug, Default)]
pub(super) struct SensorInputs {
    attitude: Option<ATTITUDE_DATA>,
}

impl SensorInputs {
    /// ODOMETRY → an odometry input.
    pub(super) fn odometry(o: &ODOMETRY_DATA) -> Result<Input, AdapterError> {
        Ok(Input::Odometry(Box::new(odometry_from_mavlink(o)?)))
    }

    /// LANDMARK_OBSERVATION → a detection input.
    pub(super) fn landmark(obs: &LANDMARK_OBSERVATION_DATA) -> Result<Input, AdapterError> {
        Ok(Input::Detection(detection_from_mavlink(obs)?))
    }

    /// Keeps `att` for the next LOCAL_POSITION_NED; a non-finite one is refused and the last
    /// good one stays.
    pub(super) fn on_attitude(&mut self, att: &ATTITUDE_DATA) -> Result<(), AdapterError> {
        let angles = [
            ("ATTITUDE.roll", att.roll),
            ("ATTITUDE.pitch", att.pitch),
            ("ATTITUDE.yaw", att.yaw),
        ];
        for (field, v) in angles {
            if !v.is_finite() {
                return Err(AdapterError::NotFinite {
                    field,
                    value: f64::from(v),
                });
            }
        }
        self.attitude = Some(att.clone());
        Ok(())
    }

    /// LOCAL_POSITION_NED with the latest attitude → an odometry input; `None` before any
    /// attitude came.
    pub(super) fn local_position(
        &self,
        lp: &LOCAL_POSITION_NED_DATA,
    ) -> Option<Result<Input, AdapterError>> {
        let att = self.attitude.as_ref()?;
        Some(odometry_from_local_position(lp, att).map(|s| Input::Odometry(Box::new(s))))
    }
}
