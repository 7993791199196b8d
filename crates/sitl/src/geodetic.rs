//! Local ENU ↔ geodetic for the SITL, with the adapter's conversion
//! ([`sightline_mavlink::adapter::GeodeticOrigin`], WGS-84 radii of curvature at the origin), so the
//! vehicle reads waypoints exactly as the companion wrote them.

use nalgebra::Vector3;

use sightline_mavlink::adapter::GeodeticOrigin;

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
    fn adapter(&self) -> GeodeticOrigin {
        // Validated on load (|lat| ≤ 89, |lon| ≤ 180); the struct literal keeps this infallible.
        GeodeticOrigin {
            lat_deg: self.lat_deg,
            lon_deg: self.lon_deg,
            alt_amsl_m: self.alt_m,
        }
    }

    /// (metres per degree of latitude, of longitude) at the origin, from the adapter's chart.
    fn m_per_deg(&self) -> (f64, f64) {
        let o = self.adapter();
        // One tenth of a degree each way, measured with the adapter's own conversion.
        let (e, n) = o
            .lat_lon_deg_e7_to_enu(
                ((self.lat_deg + 0.1) * 1e7).round() as i32,
                ((self.lon_deg + 0.1) * 1e7).round() as i32,
            )
            .unwrap_or((11_131.9, 11_131.9));
        let dlat = (((self.lat_deg + 0.1) * 1e7).round() * 1e-7) - self.lat_deg;
        let dlon = (((self.lon_deg + 0.1) * 1e7).round() * 1e-7) - self.lon_deg;
        (n / dlat, e / dlon)
    }

    /// ENU metres → (latitude deg, longitude deg, altitude AMSL m), unquantised.
    pub fn to_geodetic(&self, p_world: &Vector3<f64>) -> (f64, f64, f64) {
        let (m_lat, m_lon) = self.m_per_deg();
        (
            self.lat_deg + p_world.y / m_lat,
            self.lon_deg + p_world.x / m_lon,
            self.alt_m + p_world.z,
        )
    }

    /// (latitude deg, longitude deg, altitude AMSL m) → ENU metres.
    pub fn to_enu(&self, lat_deg: f64, lon_deg: f64, alt_m: f64) -> Vector3<f64> {
        let (m_lat, m_lon) = self.m_per_deg();
        Vector3::new(
            (lon_deg - self.lon_deg) * m_lon,
            (lat_deg - self.lat_deg) * m_lat,
            alt_m - self.alt_m,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_agreement_with_the_adapter() {
        let o = GeoOrigin {
            lat_deg: 32.0,
            lon_deg: 35.0,
            alt_m: 100.0,
        };
        let p = Vector3::new(123.4, -56.7, 8.9);
        let (lat, lon, alt) = o.to_geodetic(&p);
        assert!((o.to_enu(lat, lon, alt) - p).norm() < 1e-9);
        // What the companion computes with the adapter lands within degE7 quantisation (~1 cm).
        let (lat_e7, lon_e7) = o.adapter().enu_to_lat_lon_deg_e7(p.x, p.y).unwrap();
        let q = o.to_enu(f64::from(lat_e7) * 1e-7, f64::from(lon_e7) * 1e-7, alt);
        assert!((q - p).norm() < 0.02, "{q:?}");
        // One degree of latitude at 32° is about 110.9 km (WGS-84 meridian radius).
        let d = o.to_enu(33.0, 35.0, 100.0).y;
        assert!((d - 110_900.0).abs() < 100.0, "{d}");
    }
}
