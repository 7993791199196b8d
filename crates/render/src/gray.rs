//! An 8-bit grayscale image, row-major, and its PNG input and output.

use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::Path;

use image::codecs::png::PngDecoder;
use image::{ColorType, DynamicImage, ImageDecoder, ImageEncoder, Limits};

use crate::error::RenderError;

/// The eight bytes every PNG file starts with.
const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', 0x0d, 0x0a, 0x1a, 0x0a];

/// An 8-bit grayscale image: pixel `(x, y)` is `data[y·width + x]`, x right, y down.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// `width·height` bytes, row-major.
    pub data: Vec<u8>,
}

impl GrayImage {
    /// A `width × height` image filled with `value`.
    pub fn filled(width: u32, height: u32, value: u8) -> Self {
        GrayImage {
            width,
            height,
            data: vec![value; width as usize * height as usize],
        }
    }

    /// The pixel at column `x`, row `y`, or `None` outside the image.
    pub fn get(&self, x: u32, y: u32) -> Option<u8> {
        (x < self.width && y < self.height)
            .then(|| {
                self.data
                    .get(y as usize * self.width as usize + x as usize)
                    .copied()
            })
            .flatten()
    }

    /// Whether `data` holds exactly `width·height` bytes and the image is not empty.
    pub fn validate(&self) -> Result<(), RenderError> {
        let expected = self.width as usize * self.height as usize;
        crate::error::check(
            || "image.width_px·height_px".into(),
            expected as f64,
            expected > 0,
            "must be > 0",
        )?;
        crate::error::check(
            || "image.data.len()".into(),
            self.data.len() as f64,
            self.data.len() == expected,
            "must equal width·height",
        )
    }

    /// Writes the image as an 8-bit grayscale PNG.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<(), RenderError> {
        let path = path.as_ref();
        // The encoder panics on a size mismatch; refuse it first.
        self.validate()?;
        let file = File::create(path).map_err(|source| RenderError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut out = std::io::BufWriter::new(file);
        image::codecs::png::PngEncoder::new(&mut out)
            .write_image(
                &self.data,
                self.width,
                self.height,
                image::ExtendedColorType::L8,
            )
            .map_err(|source| RenderError::WritePng {
                path: path.to_path_buf(),
                source,
            })?;
        std::io::Write::flush(&mut out).map_err(|source| RenderError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads an 8-bit PNG (gray, gray+alpha, RGB, RGBA or palette) and converts it to gray
    /// (sRGB luma weights; alpha is dropped). 16-bit and float PNGs are refused, never scaled.
    pub fn load_png(path: impl AsRef<Path>) -> Result<GrayImage, RenderError> {
        let path = path.as_ref();
        let io = |source| RenderError::Io {
            path: path.to_path_buf(),
            source,
        };
        let corrupt = |source| RenderError::CorruptPng {
            path: path.to_path_buf(),
            source,
        };
        let mut reader = BufReader::new(File::open(path).map_err(io)?);
        let mut signature = [0u8; 8];
        match reader.read_exact(&mut signature) {
            Ok(()) if signature == PNG_SIGNATURE => {}
            Ok(()) => {
                return Err(RenderError::NotPng {
                    path: path.to_path_buf(),
                });
            }
            Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => {
                return Err(RenderError::NotPng {
                    path: path.to_path_buf(),
                });
            }
            Err(e) => return Err(io(e)),
        }
        reader.rewind().map_err(io)?;
        // The default limits cap the decoder's allocation (512 MiB), so a lying header cannot
        // exhaust memory.
        let decoder = PngDecoder::with_limits(reader, Limits::default()).map_err(corrupt)?;
        match decoder.color_type() {
            ColorType::L8 | ColorType::La8 | ColorType::Rgb8 | ColorType::Rgba8 => {}
            other => {
                return Err(RenderError::UnsupportedPng {
                    path: path.to_path_buf(),
                    color: format!("{other:?}"),
                });
            }
        }
        let luma = DynamicImage::from_decoder(decoder)
            .map_err(corrupt)?
            .into_luma8();
        let (width, height) = luma.dimensions();
        Ok(GrayImage {
            width,
            height,
            data: luma.into_raw(),
        })
    }
}
