//! Every frame conversion between MAVLink and the core, in one place: world NED ↔ ENU, body
//! FRD ↔ FLU, yaw and heading. MAVLink speaks NED (x north, y east, z down) and FRD (x forward,
//! y right, z down); the core speaks ENU (x east, y north, z up) and FLU (x forward, y left,
//! z up). The adapter and the SITL convert through these functions only.
//!
//! Both swaps are proper rotations and their own inverses: `t_enu_ned` swaps x and y and negates
//! z; `t_flu_frd` is a rotation of π about x. So a rotation body → world converts as
//! `R_enu_flu = t_enu_ned · R_ned_frd · t_flu_frd`, and back the same way.

use nalgebra::{Matrix3, Rotation3, Vector3};
use std::f64::consts::{FRAC_PI_2, PI};

/// NED → ENU (and ENU → NED): x ↔ y, z → −z.
pub fn t_enu_ned() -> Matrix3<f64> {
    Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0)
}

/// FRD → FLU (and FLU → FRD): a rotation of π about x.
pub fn t_flu_frd() -> Matrix3<f64> {
    Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0))
}

/// A world vector in NED → ENU.
pub fn enu_from_ned(v_ned: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_ned.y, v_ned.x, -v_ned.z)
}

/// A world vector in ENU → NED.
pub fn ned_from_enu(v_enu: &Vector3<f64>) -> Vector3<f64> {
    // The swap is its own inverse; named twice so call sites read in their direction.
    enu_from_ned(v_enu)
}

/// A body vector in FRD → FLU.
pub fn flu_from_frd(v_frd: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v_frd.x, -v_frd.y, -v_frd.z)
}

/// A body vector in FLU → FRD.
pub fn frd_from_flu(v_flu: &Vector3<f64>) -> Vector3<f64> {
    flu_from_frd(v_flu)
}

/// A rotation body FRD → world NED as body FLU → world ENU.
pub fn r_enu_flu_from_ned_frd(r_ned_frd: &Matrix3<f64>) -> Matrix3<f64> {
    t_enu_ned() * r_ned_frd * t_flu_frd()
}

/// A rotation body FLU → world ENU as body FRD → world NED.
pub fn r_ned_frd_from_enu_flu(r_enu_flu: &Matrix3<f64>) -> Matrix3<f64> {
    t_enu_ned() * r_enu_flu * t_flu_frd()
}

/// Body FLU → world ENU from MAVLink-style roll and pitch (FRD: roll positive right side down,
/// pitch positive nose up) and an ENU yaw: FLU pitch is −FRD pitch, roll is the same about the
/// shared forward axis.
pub fn r_enu_flu_from_frd_euler(roll_rad: f64, pitch_rad: f64, yaw_enu_rad: f64) -> Rotation3<f64> {
    Rotation3::from_euler_angles(roll_rad, -pitch_rad, yaw_enu_rad)
}

/// A body-frame FRD offset (forward, right, down) → world ENU, for a body yawed `yaw_enu_rad`
/// and level (MAVLink's BODY_*_NED/BODY_FRD position and velocity targets).
pub fn enu_from_frd_at_yaw(yaw_enu_rad: f64, v_frd: &Vector3<f64>) -> Vector3<f64> {
    Rotation3::from_axis_angle(&Vector3::z_axis(), yaw_enu_rad) * flu_from_frd(v_frd)
}

/// An angle wrapped to (−π, π].
fn wrap_pi(a: f64) -> f64 {
    let w = a.rem_euclid(2.0 * PI);
    if w > PI { w - 2.0 * PI } else { w }
}

/// ENU yaw (0 = east, counter-clockwise) → NED yaw (0 = north, clockwise), in (−π, π].
pub fn yaw_ned_from_enu(yaw_enu_rad: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw_enu_rad)
}

/// NED yaw → ENU yaw, in (−π, π] (the same reflection, its own inverse).
pub fn yaw_enu_from_ned(yaw_ned_rad: f64) -> f64 {
    wrap_pi(FRAC_PI_2 - yaw_ned_rad)
}

/// A yaw rate about ENU/FLU z (counter-clockwise positive) → about NED/FRD z (clockwise).
pub fn yaw_rate_ned_from_enu(yaw_rate_enu_radps: f64) -> f64 {
    -yaw_rate_enu_radps
}

/// ENU yaw (rad, CCW from east) → MAVLink heading (deg, CW from north) in [0, 360).
pub fn yaw_enu_rad_to_heading_deg(yaw_rad: f64) -> f64 {
    (90.0 - yaw_rad.to_degrees()).rem_euclid(360.0)
}

/// MAVLink heading (deg, CW from north) → ENU yaw (rad) in (−π, π].
pub fn heading_deg_to_yaw_enu_rad(heading_deg: f64) -> f64 {
    wrap_pi((90.0 - heading_deg).to_radians())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::UnitQuaternion;

    #[test]
    fn known_vectors() {
        // 1 m north, 2 m east, 3 m down is 2 m east, 1 m north, 3 m below.
        let ned = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(enu_from_ned(&ned), Vector3::new(2.0, 1.0, -3.0));
        assert_eq!(t_enu_ned() * ned, enu_from_ned(&ned));
        // Forward 1, right 2, down 3 is forward 1, left −2, up −3.
        let frd = Vector3::new(1.0, 2.0, 3.0);
        assert_eq!(flu_from_frd(&frd), Vector3::new(1.0, -2.0, -3.0));
        assert_eq!(t_flu_frd() * frd, flu_from_frd(&frd));
        // Facing north in ENU is yaw π/2, in NED 0; facing east: ENU 0, NED π/2, heading 90°.
        assert_relative_eq!(yaw_ned_from_enu(FRAC_PI_2), 0.0);
        assert_relative_eq!(yaw_ned_from_enu(0.0), FRAC_PI_2);
        assert_relative_eq!(yaw_enu_rad_to_heading_deg(0.0), 90.0);
        assert_relative_eq!(yaw_enu_rad_to_heading_deg(PI), 270.0);
        assert_relative_eq!(heading_deg_to_yaw_enu_rad(180.0), -FRAC_PI_2);
        // Yawed to face north (ENU yaw π/2), an offset 1 m forward and 1 m right is north-east.
        assert_relative_eq!(
            enu_from_frd_at_yaw(FRAC_PI_2, &Vector3::new(1.0, 1.0, 0.5)),
            Vector3::new(1.0, 1.0, -0.5),
            epsilon = 1e-12
        );
        // A level body facing north: FRD→NED identity, FLU→ENU a yaw of π/2.
        assert_relative_eq!(
            r_enu_flu_from_ned_frd(&Matrix3::identity()),
            *Rotation3::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2).matrix(),
            epsilon = 1e-12
        );
        assert_eq!(yaw_rate_ned_from_enu(0.5), -0.5);
    }

    #[test]
    fn round_trips() {
        let vs = [
            Vector3::new(1.5, -2.25, 3.0),
            Vector3::new(-100.0, 0.1, -0.001),
            Vector3::zeros(),
        ];
        for v in vs {
            assert_eq!(ned_from_enu(&enu_from_ned(&v)), v);
            assert_eq!(frd_from_flu(&flu_from_frd(&v)), v);
        }
        for k in -20..=20 {
            let yaw = f64::from(k) * 0.37;
            let wrapped = wrap_pi(yaw);
            assert_relative_eq!(
                yaw_enu_from_ned(yaw_ned_from_enu(yaw)),
                wrapped,
                epsilon = 1e-12
            );
            assert_relative_eq!(
                heading_deg_to_yaw_enu_rad(yaw_enu_rad_to_heading_deg(yaw)),
                wrapped,
                epsilon = 1e-12
            );
            let h = yaw_enu_rad_to_heading_deg(yaw);
            assert!((0.0..360.0).contains(&h), "{h}");
        }
        for (roll, pitch, yaw) in [(0.1, -0.2, 0.3), (-0.5, 0.4, 2.9), (1.0, 1.2, -3.0)] {
            let r = *UnitQuaternion::from_euler_angles(roll, pitch, yaw)
                .to_rotation_matrix()
                .matrix();
            assert_relative_eq!(
                r_ned_frd_from_enu_flu(&r_enu_flu_from_ned_frd(&r)),
                r,
                epsilon = 1e-12
            );
            // FRD-convention Euler angles with an ENU yaw give the same rotation as converting
            // the NED/FRD rotation with the same roll, pitch and the NED yaw.
            let r_ned_frd = Rotation3::from_euler_angles(roll, pitch, yaw_ned_from_enu(yaw));
            assert_relative_eq!(
                *r_enu_flu_from_frd_euler(roll, pitch, yaw).matrix(),
                r_enu_flu_from_ned_frd(r_ned_frd.matrix()),
                epsilon = 1e-12
            );
        }
    }
}
