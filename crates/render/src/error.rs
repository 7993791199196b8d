//! The crate's one error type: bad parameters name the field and the value, file problems the path.

use std::path::PathBuf;

/// Everything that can go wrong building a scene, loading a texture or rendering a frame.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// A parameter outside its domain.
    #[error("{field} = {value}: {expected}")]
    Invalid {
        /// Where the value sits, e.g. `intrinsics.cx_px` or `boxes[id 3].size_m[0]`.
        field: String,
        /// The offending value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
    /// Two boxes of one scene share an id (a frame lists objects by id).
    #[error("scene.boxes: id {id} appears more than once")]
    DuplicateId {
        /// The repeated id.
        id: u32,
    },
    /// The file could not be opened or read.
    #[error("{}: cannot read: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// What the operating system said.
        #[source]
        source: std::io::Error,
    },
    /// The file does not start with the PNG signature.
    #[error("{}: not a PNG file", path.display())]
    NotPng {
        /// The file.
        path: PathBuf,
    },
    /// A PNG whose pixel format we do not read (16-bit or floating-point samples).
    #[error(
        "{}: unsupported PNG pixel format {color}: 8-bit gray, gray+alpha, RGB or RGBA only",
        path.display()
    )]
    UnsupportedPng {
        /// The file.
        path: PathBuf,
        /// The decoder's name for the format, e.g. `L16`.
        color: String,
    },
    /// A PNG signature followed by data the decoder rejects (truncated, bad CRC, too large).
    #[error("{}: corrupt PNG: {source}", path.display())]
    CorruptPng {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
    /// Writing a PNG failed.
    #[error("{}: cannot write PNG: {source}", path.display())]
    WritePng {
        /// The file.
        path: PathBuf,
        /// The encoder's (or the file system's) error.
        #[source]
        source: image::ImageError,
    },
}

/// `Ok` when `ok`, else [`RenderError::Invalid`] naming `field` and `value`.
pub(crate) fn check(
    field: impl FnOnce() -> String,
    value: f64,
    ok: bool,
    expected: &'static str,
) -> Result<(), RenderError> {
    if ok {
        Ok(())
    } else {
        Err(RenderError::Invalid {
            field: field(),
            value,
            expected,
        })
    }
}
