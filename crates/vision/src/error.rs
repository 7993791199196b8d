//! One error type for the crate: OpenCV failures and bad input, both as values.

use crate::image::PixelBox;

/// Everything that can go wrong while extracting or matching.
///
/// OpenCV's own error type stays inside the crate: a failure becomes [`VisionError::OpenCv`]
/// with the operation that failed and OpenCV's code and message, so callers match on our types.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum VisionError {
    /// An OpenCV call failed.
    #[error("OpenCV failed in {op}: code {code}: {message}")]
    OpenCv {
        /// The operation that failed, e.g. `"SIFT detect_and_compute"`.
        op: &'static str,
        /// OpenCV's error code (`cv::Error::Code`).
        code: i32,
        /// OpenCV's message.
        message: String,
    },
    /// The image has no pixels.
    #[error("empty image ({width}x{height}): a frame needs at least one pixel")]
    EmptyImage {
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
    },
    /// The pixel buffer does not hold `width * height` bytes.
    #[error("image data holds {actual} bytes, but {width}x{height} gray needs {expected}")]
    DataLength {
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
        /// `width * height`.
        expected: usize,
        /// `data.len()`.
        actual: usize,
    },
    /// The region is not finite, is inverted, or does not overlap the image.
    #[error("region {region:?} does not overlap the {width}x{height} image with positive area")]
    RegionOutsideImage {
        /// The region as given.
        region: PixelBox,
        /// Image width in pixels.
        width: u32,
        /// Image height in pixels.
        height: u32,
    },
    /// A parameter is out of its range.
    #[error("invalid matcher parameter `{key}` = {value}: {reason}")]
    InvalidParam {
        /// The parameter's key, as spelled in the config.
        key: &'static str,
        /// The offending value, printed.
        value: String,
        /// The accepted range, or why the value is refused.
        reason: &'static str,
    },
    /// A line of sight that is not a finite non-zero vector.
    #[error("line of sight {los:?} is not a finite non-zero vector")]
    BadLineOfSight {
        /// The vector as given.
        los: [f64; 3],
    },
    /// Keypoints and descriptor bytes disagree in count.
    #[error("{keypoints} keypoints need {expected} descriptor bytes, got {actual}")]
    FeaturesShape {
        /// Number of keypoints.
        keypoints: usize,
        /// `keypoints * 128`.
        expected: usize,
        /// Descriptor bytes given.
        actual: usize,
    },
}

/// Wraps an OpenCV result, naming the operation.
pub(crate) trait CvContext<T> {
    /// Converts OpenCV's error into [`VisionError::OpenCv`] for `op`.
    fn op(self, op: &'static str) -> Result<T, VisionError>;
}

impl<T> CvContext<T> for opencv::Result<T> {
    fn op(self, op: &'static str) -> Result<T, VisionError> {
        self.map_err(|e| VisionError::OpenCv {
            op,
            code: e.code,
            message: e.message,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opencv_errors_keep_the_operation_code_and_message() {
        let failed: opencv::Result<()> =
            Err(opencv::Error::new(opencv::core::StsBadArg, "bad size"));
        let err = failed.op("SIFT detect_and_compute").expect_err("failed");
        assert_eq!(
            err,
            VisionError::OpenCv {
                op: "SIFT detect_and_compute",
                code: opencv::core::StsBadArg,
                message: "bad size".to_owned(),
            }
        );
        assert!(err.to_string().contains("SIFT detect_and_compute"));
    }
}
