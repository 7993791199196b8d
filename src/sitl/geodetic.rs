//! Local tangent plane ↔ geodetic, the way ArduPilot's `Location` does it (flat earth around the
//! origin, longitude scaled by cos(latitude)), so waypoints convert the same on both sides.

use nalgebra::Vector3;

/// Metres per 1e-7 degree of latitude (ArduPilot's LOCATION_SCALING_FACTOR).
const M_PER_DEG_E7: f64 = 0.011_131_884_502_145_034;

/// The geodetic origin of the world's ENU frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GeoOrigin {
    /// Latitude (deg).
    pub lat_deg: f64,
    /// Longitude (deg).
    pub lon_deg: f64,
    /// Altitude above mean sea level (m) of ENU z = 0.
    pub alt_m: f64,
}

impl GeoOrigin {
    fn lon_scale(&self) -> f64 {
        self.lat_deg.to_radians().cos().max(0.01)
    }

    /// ENU metres → (latitude deg, longitude deg, altitude AMSL m).
    pub fn to_geodetic(&self, p_world: &Vector3<f64>) -> (f64, f64, f64) {
        let lat = self.lat_deg + p_world.y / M_PER_DEG_E7 * 1e-7;
        let lon = self.lon_deg + p_world.x / (M_PER_DEG_E7 * self.lon_scale()) * 1e-7;
        (lat, lon, self.alt_m + p_world.z)
    }

    /// (latitude deg, longitude deg, altitude AMSL m) → ENU metres.
    pub fn to_enu(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> Vector3<f64> {
        Vector3::new(
            (lon_deg - self.lon_deg) * 1e7 * M_PER_DEG_E7 * self.lon_scale(),
            (lat_deg - self.lat_deg) * 1e7 * M_PER_DEG_E7,
            alt_m - self.alt_m,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_scale() {
        let o = GeoOrigin {
            lat_deg: 32.0,
            lon_deg: 35.0,
            alt_m: 100.0,
        };
        let p = Vector3::new(123.4, -56.7, 8.9);
        let (lat, lon, alt) = o.to_geodetic(&p);
        assert!((o.to_enu(lat, lon, alt) - p).norm() < 1e-9);
        // One degree of latitude is about 111.3 km.
        assert!((o.to_enu(33.0, 35.0, 100.0).y - 111_318.845).abs() < 0.01);
        assert!(
            (o.to_enu(32.0, 36.0, 100.0).x - 111_318.845 * 32f64.to_radians().cos()).abs() < 0.01
        );
    }
}
