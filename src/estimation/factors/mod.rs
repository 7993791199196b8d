//! Measurement models: priors, between factors, bearing–range and range–azimuth–elevation.
