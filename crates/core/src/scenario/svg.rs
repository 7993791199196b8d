//! A small SVG plotter for the scenario's figures: line series, markers, covariance ellipses,
//! axes with "nice" ticks, labels, a title and a legend. Renders to a string (no I/O).

use std::fmt::Write as _;

/// Marker shapes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shape {
    /// A filled circle.
    Circle,
    /// A filled square.
    Square,
    /// A filled, upward triangle.
    Triangle,
    /// A diagonal cross.
    Cross,
    /// A filled diamond.
    Diamond,
}

/// A polyline in data coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct Line {
    /// Legend entry, if any.
    pub label: Option<String>,
    /// Points, data units.
    pub points: Vec<(f64, f64)>,
    /// CSS colour.
    pub color: String,
    /// Stroke width, pixels.
    pub width: f64,
    /// SVG dash array ("6 4"), or none for a solid line.
    pub dash: Option<String>,
}

/// A set of markers in data coordinates.
#[derive(Clone, Debug, PartialEq)]
pub struct Markers {
    /// Legend entry, if any.
    pub label: Option<String>,
    /// Positions, data units.
    pub points: Vec<(f64, f64)>,
    /// Shape.
    pub shape: Shape,
    /// CSS colour.
    pub color: String,
    /// Size (half-width), pixels.
    pub size: f64,
}

/// A covariance ellipse `{x : (x − c)ᵀ Σ⁻¹ (x − c) = k²}`.
#[derive(Clone, Debug, PartialEq)]
pub struct Ellipse {
    /// Centre, data units.
    pub center: (f64, f64),
    /// Covariance `[[σxx, σxy], [σxy, σyy]]`, data units squared.
    pub covariance: [[f64; 2]; 2],
    /// Number of sigmas `k`.
    pub sigmas: f64,
    /// CSS colour.
    pub color: String,
}

impl Ellipse {
    /// Boundary points of the ellipse, data units.
    pub fn outline(&self, n: usize) -> Vec<(f64, f64)> {
        let [[a, b], [_, d]] = self.covariance;
        // Eigen-decomposition of the symmetric 2×2 matrix.
        let mean = 0.5 * (a + d);
        let diff = 0.5 * (a - d);
        let rad = (diff * diff + b * b).sqrt();
        let l1 = (mean + rad).max(0.0);
        let l2 = (mean - rad).max(0.0);
        let theta = 0.5 * (2.0 * b).atan2(a - d);
        let (s1, s2) = (self.sigmas * l1.sqrt(), self.sigmas * l2.sqrt());
        let (c, s) = (theta.cos(), theta.sin());
        (0..=n)
            .map(|i| {
                let t = i as f64 / n as f64 * std::f64::consts::TAU;
                let (u, v) = (s1 * t.cos(), s2 * t.sin());
                (self.center.0 + c * u - s * v, self.center.1 + s * u + c * v)
            })
            .collect()
    }
}

/// A vertical reference line with a caption (e.g. the planning point on a time axis).
#[derive(Clone, Debug, PartialEq)]
pub struct VLine {
    /// Position on the x axis, data units.
    pub x: f64,
    /// Caption written next to it.
    pub caption: String,
    /// CSS colour.
    pub color: String,
}

/// A figure with one pair of axes.
#[derive(Clone, Debug, PartialEq)]
pub struct Plot {
    /// Title, at the top.
    pub title: String,
    /// Optional second title line (smaller).
    pub subtitle: Option<String>,
    /// x-axis label with units.
    pub x_label: String,
    /// y-axis label with units.
    pub y_label: String,
    /// Same scale on both axes (for maps).
    pub equal_aspect: bool,
    /// Whether the y axis starts at zero (for non-negative quantities).
    pub y_from_zero: bool,
    /// Total width, pixels.
    pub width: f64,
    /// Total height, pixels.
    pub height: f64,
    /// Lines, drawn in order.
    pub lines: Vec<Line>,
    /// Ellipses, drawn under the markers.
    pub ellipses: Vec<Ellipse>,
    /// Legend entry for the ellipses, if any.
    pub ellipse_label: Option<String>,
    /// Markers, drawn last.
    pub markers: Vec<Markers>,
    /// Vertical reference lines.
    pub vlines: Vec<VLine>,
}

const MARGIN_LEFT: f64 = 78.0;
const MARGIN_RIGHT: f64 = 330.0;
const MARGIN_TOP: f64 = 64.0;
const MARGIN_BOTTOM: f64 = 58.0;

/// A "nice" tick step (1, 2 or 5 × 10^k) giving about `target` intervals over `span`.
pub fn nice_step(span: f64, target: f64) -> f64 {
    if !(span.is_finite() && span > 0.0) {
        return 1.0;
    }
    let raw = span / target.max(1.0);
    let mag = 10f64.powf(raw.log10().floor());
    let f = raw / mag;
    let nice = if f < 1.5 {
        1.0
    } else if f < 3.5 {
        2.0
    } else if f < 7.5 {
        5.0
    } else {
        10.0
    };
    nice * mag
}

fn fmt_tick(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    let s = format!("{v:.decimals$}");
    if s.trim_start_matches('-')
        .chars()
        .all(|c| c == '0' || c == '.')
    {
        "0".to_string()
    } else {
        s
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

struct Frame {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    left: f64,
    top: f64,
    w: f64,
    h: f64,
}

impl Frame {
    fn px(&self, x: f64) -> f64 {
        self.left + (x - self.x0) / (self.x1 - self.x0) * self.w
    }
    fn py(&self, y: f64) -> f64 {
        self.top + (self.y1 - y) / (self.y1 - self.y0) * self.h
    }
}

impl Plot {
    /// An empty plot of the default size.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Plot {
            title: title.into(),
            subtitle: None,
            x_label: x_label.into(),
            y_label: y_label.into(),
            equal_aspect: false,
            y_from_zero: false,
            width: 1100.0,
            height: 640.0,
            lines: Vec::new(),
            ellipses: Vec::new(),
            ellipse_label: None,
            markers: Vec::new(),
            vlines: Vec::new(),
        }
    }

    fn data_bounds(&self) -> (f64, f64, f64, f64) {
        let mut pts: Vec<(f64, f64)> = Vec::new();
        for l in &self.lines {
            pts.extend(&l.points);
        }
        for m in &self.markers {
            pts.extend(&m.points);
        }
        for e in &self.ellipses {
            pts.extend(e.outline(24));
        }
        for v in &self.vlines {
            pts.push((v.x, f64::NAN));
        }
        let xs = pts.iter().map(|p| p.0).filter(|v| v.is_finite());
        let ys = pts.iter().map(|p| p.1).filter(|v| v.is_finite());
        let (mut x0, mut x1) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        let (mut y0, mut y1) = ys.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
        if !x0.is_finite() {
            (x0, x1) = (0.0, 1.0);
        }
        if !y0.is_finite() {
            (y0, y1) = (0.0, 1.0);
        }
        if self.y_from_zero {
            y0 = y0.min(0.0);
        }
        if x1 - x0 < 1e-12 {
            (x0, x1) = (x0 - 0.5, x1 + 0.5);
        }
        if y1 - y0 < 1e-12 {
            (y0, y1) = (y0 - 0.5, y1 + 0.5);
        }
        (x0, x1, y0, y1)
    }

    fn frame(&self) -> (Frame, f64, f64) {
        let (mut x0, mut x1, mut y0, mut y1) = self.data_bounds();
        let w = self.width - MARGIN_LEFT - MARGIN_RIGHT;
        let h = self.height - MARGIN_TOP - MARGIN_BOTTOM;
        // Pad 4% and snap outward to the tick grid.
        let (px, py) = (0.04 * (x1 - x0), 0.04 * (y1 - y0));
        if self.equal_aspect {
            x0 -= px;
            x1 += px;
        }
        if !(self.y_from_zero && y0 >= 0.0) {
            y0 -= py;
        }
        y1 += py;
        if self.equal_aspect {
            // Widen the narrower range so one data unit has the same length on both axes.
            let scale = ((x1 - x0) / w).max((y1 - y0) / h);
            let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
            (x0, x1) = (cx - 0.5 * scale * w, cx + 0.5 * scale * w);
            (y0, y1) = (cy - 0.5 * scale * h, cy + 0.5 * scale * h);
        }
        let xs = nice_step(x1 - x0, w / 90.0);
        let ys = nice_step(y1 - y0, h / 60.0);
        if !self.equal_aspect {
            x0 = (x0 / xs).floor() * xs;
            x1 = (x1 / xs).ceil() * xs;
            y0 = (y0 / ys).floor() * ys;
            y1 = (y1 / ys).ceil() * ys;
        }
        (
            Frame {
                x0,
                x1,
                y0,
                y1,
                left: MARGIN_LEFT,
                top: MARGIN_TOP,
                w,
                h,
            },
            xs,
            ys,
        )
    }

    /// Renders the figure as a standalone SVG document.
    pub fn render(&self) -> String {
        let (f, xs, ys) = self.frame();
        let mut s = String::new();
        let _ = writeln!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="Helvetica, Arial, sans-serif">"#,
            w = self.width,
            h = self.height
        );
        let _ = writeln!(
            s,
            r#"<rect x="0" y="0" width="{}" height="{}" fill="white"/>"#,
            self.width, self.height
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="28" font-size="19" font-weight="bold" text-anchor="middle">{}</text>"#,
            self.width / 2.0,
            escape(&self.title)
        );
        if let Some(sub) = &self.subtitle {
            let _ = writeln!(
                s,
                r##"<text x="{}" y="48" font-size="13" fill="#444" text-anchor="middle">{}</text>"##,
                self.width / 2.0,
                escape(sub)
            );
        }
        // Grid and ticks.
        let _ = writeln!(s, r##"<g font-size="12" fill="#222">"##);
        let mut x = (f.x0 / xs).ceil() * xs;
        while x <= f.x1 + 1e-9 * xs {
            let p = f.px(x);
            let _ = writeln!(
                s,
                r##"<line x1="{p:.2}" y1="{t:.2}" x2="{p:.2}" y2="{b:.2}" stroke="#e4e4e4"/><line x1="{p:.2}" y1="{b:.2}" x2="{p:.2}" y2="{b5:.2}" stroke="#222"/><text x="{p:.2}" y="{ty:.2}" text-anchor="middle">{lab}</text>"##,
                t = f.top,
                b = f.top + f.h,
                b5 = f.top + f.h + 5.0,
                ty = f.top + f.h + 19.0,
                lab = fmt_tick(x, xs)
            );
            x += xs;
        }
        let mut y = (f.y0 / ys).ceil() * ys;
        while y <= f.y1 + 1e-9 * ys {
            let p = f.py(y);
            let _ = writeln!(
                s,
                r##"<line x1="{l:.2}" y1="{p:.2}" x2="{r:.2}" y2="{p:.2}" stroke="#e4e4e4"/><line x1="{l5:.2}" y1="{p:.2}" x2="{l:.2}" y2="{p:.2}" stroke="#222"/><text x="{tx:.2}" y="{p4:.2}" text-anchor="end">{lab}</text>"##,
                l = f.left,
                r = f.left + f.w,
                l5 = f.left - 5.0,
                tx = f.left - 8.0,
                p4 = p + 4.0,
                lab = fmt_tick(y, ys)
            );
            y += ys;
        }
        let _ = writeln!(s, "</g>");
        let _ = writeln!(
            s,
            r##"<rect x="{}" y="{}" width="{}" height="{}" fill="none" stroke="#222"/>"##,
            f.left, f.top, f.w, f.h
        );
        let _ = writeln!(
            s,
            r#"<text x="{}" y="{}" font-size="14" text-anchor="middle">{}</text>"#,
            f.left + f.w / 2.0,
            self.height - 14.0,
            escape(&self.x_label)
        );
        let _ = writeln!(
            s,
            r#"<text x="20" y="{cy}" font-size="14" text-anchor="middle" transform="rotate(-90 20 {cy})">{}</text>"#,
            escape(&self.y_label),
            cy = f.top + f.h / 2.0
        );
        // Clip the data to the plot area.
        let _ = writeln!(
            s,
            r#"<defs><clipPath id="area"><rect x="{}" y="{}" width="{}" height="{}"/></clipPath></defs><g clip-path="url(#area)">"#,
            f.left, f.top, f.w, f.h
        );
        for v in &self.vlines {
            let p = f.px(v.x);
            let _ = writeln!(
                s,
                r#"<line x1="{p:.2}" y1="{}" x2="{p:.2}" y2="{}" stroke="{}" stroke-dasharray="3 3"/><text x="{:.2}" y="{}" font-size="12" fill="{}">{}</text>"#,
                f.top,
                f.top + f.h,
                v.color,
                p + 4.0,
                f.top + 16.0,
                v.color,
                escape(&v.caption)
            );
        }
        for e in &self.ellipses {
            let pts: Vec<String> = e
                .outline(48)
                .iter()
                .map(|(x, y)| format!("{:.2},{:.2}", f.px(*x), f.py(*y)))
                .collect();
            let _ = writeln!(
                s,
                r#"<polygon points="{}" fill="{c}" fill-opacity="0.10" stroke="{c}" stroke-width="1"/>"#,
                pts.join(" "),
                c = e.color
            );
        }
        for l in &self.lines {
            if l.points.is_empty() {
                continue;
            }
            let pts: Vec<String> = l
                .points
                .iter()
                .map(|(x, y)| format!("{:.2},{:.2}", f.px(*x), f.py(*y)))
                .collect();
            let dash = l
                .dash
                .as_ref()
                .map(|d| format!(r#" stroke-dasharray="{d}""#))
                .unwrap_or_default();
            let _ = writeln!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{}" stroke-width="{}" stroke-linejoin="round"{dash}/>"#,
                pts.join(" "),
                l.color,
                l.width
            );
        }
        for m in &self.markers {
            for (x, y) in &m.points {
                s.push_str(&marker(m.shape, f.px(*x), f.py(*y), m.size, &m.color));
                s.push('\n');
            }
        }
        let _ = writeln!(s, "</g>");
        self.legend(&mut s, &f);
        s.push_str("</svg>\n");
        s
    }

    fn legend(&self, s: &mut String, f: &Frame) {
        let x = f.left + f.w + 16.0;
        let mut y = f.top + 8.0;
        let _ = writeln!(s, r#"<g font-size="13">"#);
        for l in &self.lines {
            if let Some(label) = &l.label {
                let dash = l
                    .dash
                    .as_ref()
                    .map(|d| format!(r#" stroke-dasharray="{d}""#))
                    .unwrap_or_default();
                let _ = writeln!(
                    s,
                    r#"<line x1="{x}" y1="{y}" x2="{}" y2="{y}" stroke="{}" stroke-width="{}"{dash}/><text x="{}" y="{}">{}</text>"#,
                    x + 28.0,
                    l.color,
                    l.width.max(1.5),
                    x + 36.0,
                    y + 4.5,
                    escape(label)
                );
                y += 21.0;
            }
        }
        if let (Some(label), Some(e)) = (&self.ellipse_label, self.ellipses.first()) {
            let _ = writeln!(
                s,
                r#"<ellipse cx="{}" cy="{y}" rx="13" ry="6" fill="{c}" fill-opacity="0.10" stroke="{c}"/><text x="{}" y="{}">{}</text>"#,
                x + 14.0,
                x + 36.0,
                y + 4.5,
                escape(label),
                c = e.color
            );
            y += 21.0;
        }
        for m in &self.markers {
            if let Some(label) = &m.label {
                s.push_str(&marker(m.shape, x + 14.0, y, m.size, &m.color));
                let _ = writeln!(
                    s,
                    r#"<text x="{}" y="{}">{}</text>"#,
                    x + 36.0,
                    y + 4.5,
                    escape(label)
                );
                y += 21.0;
            }
        }
        let _ = writeln!(s, "</g>");
    }
}

fn marker(shape: Shape, x: f64, y: f64, r: f64, color: &str) -> String {
    match shape {
        Shape::Circle => format!(r#"<circle cx="{x:.2}" cy="{y:.2}" r="{r}" fill="{color}"/>"#),
        Shape::Square => {
            format!(
                r#"<rect x="{:.2}" y="{:.2}" width="{}" height="{}" fill="{color}"/>"#,
                x - r,
                y - r,
                2.0 * r,
                2.0 * r
            )
        }
        Shape::Triangle => format!(
            r#"<polygon points="{:.2},{:.2} {:.2},{:.2} {:.2},{:.2}" fill="{color}"/>"#,
            x,
            y - r * 1.2,
            x - r,
            y + r * 0.8,
            x + r,
            y + r * 0.8
        ),
        Shape::Diamond => format!(
            r#"<polygon points="{:.2},{:.2} {:.2},{:.2} {:.2},{:.2} {:.2},{:.2}" fill="{color}"/>"#,
            x,
            y - r * 1.3,
            x + r,
            y,
            x,
            y + r * 1.3,
            x - r,
            y
        ),
        Shape::Cross => format!(
            r#"<path d="M{:.2},{:.2} L{:.2},{:.2} M{:.2},{:.2} L{:.2},{:.2}" stroke="{color}" stroke-width="2"/>"#,
            x - r,
            y - r,
            x + r,
            y + r,
            x - r,
            y + r,
            x + r,
            y - r
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_steps_are_one_two_five() {
        assert_eq!(nice_step(100.0, 10.0), 10.0);
        assert_eq!(nice_step(100.0, 6.0), 20.0);
        assert_eq!(nice_step(3.0, 6.0), 0.5);
        assert_eq!(fmt_tick(-0.0, 0.5), "0");
        assert_eq!(fmt_tick(2.5, 0.5), "2.5");
    }

    #[test]
    fn an_ellipse_outline_matches_its_covariance() {
        let e = Ellipse {
            center: (1.0, 2.0),
            covariance: [[4.0, 0.0], [0.0, 1.0]],
            sigmas: 3.0,
            color: "red".into(),
        };
        let pts = e.outline(4);
        assert!((pts[0].0 - 7.0).abs() < 1e-12 && (pts[0].1 - 2.0).abs() < 1e-12);
        assert!((pts[1].0 - 1.0).abs() < 1e-12 && (pts[1].1 - 5.0).abs() < 1e-12);
        // A rotated one: every outline point has Mahalanobis distance k.
        let e = Ellipse {
            center: (0.0, 0.0),
            covariance: [[2.0, 0.8], [0.8, 1.0]],
            sigmas: 2.0,
            color: "red".into(),
        };
        let det = 2.0 - 0.64;
        for (x, y) in e.outline(16) {
            let m = (1.0 * x * x - 1.6 * x * y + 2.0 * y * y) / det;
            assert!((m - 4.0).abs() < 1e-9, "{m}");
        }
    }

    #[test]
    fn a_plot_renders_axes_labels_legend_and_data() {
        let mut p = Plot::new("Title & more", "x [m]", "y [m]");
        p.lines.push(Line {
            label: Some("path".into()),
            points: vec![(0.0, 0.0), (10.0, 5.0)],
            color: "blue".into(),
            width: 2.0,
            dash: None,
        });
        p.markers.push(Markers {
            label: Some("landmark".into()),
            points: vec![(5.0, 5.0)],
            shape: Shape::Diamond,
            color: "black".into(),
            size: 5.0,
        });
        let svg = p.render();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        for needle in [
            "Title &amp; more",
            "x [m]",
            "y [m]",
            ">path<",
            ">landmark<",
            "<polyline",
            ">10<",
        ] {
            assert!(svg.contains(needle), "missing {needle}");
        }
    }
}
