//! Borrowed gray images and pixel regions: the crate's input types.

use serde::{Deserialize, Serialize};

use crate::error::VisionError;

/// An 8-bit gray image, row-major, borrowed from the caller (a rendered or captured frame).
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width * height` bytes, row after row, top row first.
    pub data: &'a [u8],
}

impl<'a> ImageView<'a> {
    /// Checks the shape and builds the view.
    pub fn new(width: u32, height: u32, data: &'a [u8]) -> Result<Self, VisionError> {
        let view = Self {
            width,
            height,
            data,
        };
        view.validate()?;
        Ok(view)
    }

    /// Refuses an empty image and a buffer whose length is not `width * height`.
    pub fn validate(&self) -> Result<(), VisionError> {
        if self.width == 0 || self.height == 0 {
            return Err(VisionError::EmptyImage {
                width: self.width,
                height: self.height,
            });
        }
        let expected = self.width as usize * self.height as usize;
        if self.data.len() != expected {
            return Err(VisionError::DataLength {
                width: self.width,
                height: self.height,
                expected,
                actual: self.data.len(),
            });
        }
        Ok(())
    }
}

/// An axis-aligned box in image pixels: u right, v down, pixel centres at integer coordinates
/// (OpenCV's convention), so pixel column `i` spans `[i - 0.5, i + 0.5)`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PixelBox {
    /// Left edge, pixels.
    pub u_min: f64,
    /// Top edge, pixels.
    pub v_min: f64,
    /// Right edge, pixels.
    pub u_max: f64,
    /// Bottom edge, pixels.
    pub v_max: f64,
}

impl PixelBox {
    /// Whether a point lies inside the box (edges included).
    pub fn contains(&self, u: f64, v: f64) -> bool {
        u >= self.u_min && u <= self.u_max && v >= self.v_min && v <= self.v_max
    }

    /// The box grown by `margin` on every side.
    pub fn grown(&self, margin: f64) -> Self {
        Self {
            u_min: self.u_min - margin,
            v_min: self.v_min - margin,
            u_max: self.u_max + margin,
            v_max: self.v_max + margin,
        }
    }
}

/// Integer pixel window `[col0, col1) x [row0, row1)` inside an image.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Window {
    pub col0: u32,
    pub row0: u32,
    pub col1: u32,
    pub row1: u32,
}

impl Window {
    /// The pixels whose centres fall in `region`, clipped to a `width x height` image; `None`
    /// when nothing is left.
    pub fn covering(region: &PixelBox, width: u32, height: u32) -> Option<Self> {
        let finite = [region.u_min, region.v_min, region.u_max, region.v_max]
            .iter()
            .all(|x| x.is_finite());
        if !finite || region.u_min > region.u_max || region.v_min > region.v_max {
            return None;
        }
        // A pixel centre c is inside when min <= c <= max; clamp before the casts.
        let lo = |x: f64, n: u32| x.ceil().clamp(0.0, f64::from(n)) as u32;
        let hi = |x: f64, n: u32| (x.floor() + 1.0).clamp(0.0, f64::from(n)) as u32;
        let w = Self {
            col0: lo(region.u_min, width),
            row0: lo(region.v_min, height),
            col1: hi(region.u_max, width),
            row1: hi(region.v_max, height),
        };
        (w.col0 < w.col1 && w.row0 < w.row1).then_some(w)
    }

    pub fn width(&self) -> u32 {
        self.col1 - self.col0
    }

    pub fn height(&self) -> u32 {
        self.row1 - self.row0
    }

    /// Copies the window out of `image` into `out` (`width * height` bytes, row-major), so
    /// that SIFT sees the window alone.
    pub fn copy_into(&self, image: &ImageView<'_>, out: &mut [u8]) {
        let (w, stride) = (self.width() as usize, image.width as usize);
        for (i, row) in (self.row0..self.row1).enumerate() {
            let start = row as usize * stride + self.col0 as usize;
            out[i * w..(i + 1) * w].copy_from_slice(&image.data[start..start + w]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn window_clips_to_the_image_and_refuses_what_is_outside() {
        let b = |u_min, v_min, u_max, v_max| PixelBox {
            u_min,
            v_min,
            u_max,
            v_max,
        };
        let w = Window::covering(&b(-10.0, 2.5, 5.0, 7.0), 8, 6).unwrap();
        assert_eq!(
            w,
            Window {
                col0: 0,
                row0: 3,
                col1: 6,
                row1: 6
            }
        );
        assert!(Window::covering(&b(8.5, 0.0, 20.0, 5.0), 8, 6).is_none());
        assert!(Window::covering(&b(3.0, 0.0, 2.0, 5.0), 8, 6).is_none());
        assert!(Window::covering(&b(f64::NAN, 0.0, 2.0, 5.0), 8, 6).is_none());
        // A box between two pixel centres holds none.
        assert!(Window::covering(&b(2.2, 0.0, 2.8, 5.0), 8, 6).is_none());
    }
}
