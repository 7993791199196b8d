//! Graph and trajectory files: g2o, GTSAM plain formats, TUM.
