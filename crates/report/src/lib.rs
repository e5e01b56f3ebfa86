//! kitpick's HTML reports, built one way for the kit report and both
//! evaluation reports: a [`Page`] whose every text is escaped (labels,
//! failure texts and reasons come from orders and journals, so they are
//! data, never markup), captioned figures, SVG histograms with labelled
//! axes ([`histogram_svg`], plotters' SVG backend: no font or system
//! library), and the robot's route drawn on the site map ([`route_svg`]).

use kitpick_geometry::Footprint;
use plotters::prelude::*;
use std::fmt::Write;

/// A report that could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    /// The plotting library refused the chart.
    #[error("cannot draw the {what} chart: {detail}")]
    Chart {
        /// Which chart.
        what: String,
        /// Plotters' words.
        detail: String,
    },
}

/// Text made safe to stand in HTML, in element content and in quoted attributes.
pub fn escape(s: &str) -> String {
    html_escape::encode_quoted_attribute(s).into_owned()
}

/// A table cell: its text (escaped when written) and an optional CSS class.
#[derive(Debug, Clone, Default)]
pub struct Cell {
    /// The text.
    pub text: String,
    /// CSS class (`ok`, `bad`), if any.
    pub class: Option<&'static str>,
}

impl<T: Into<String>> From<T> for Cell {
    fn from(t: T) -> Self {
        Cell {
            text: t.into(),
            class: None,
        }
    }
}

impl Cell {
    /// A ✓ or ✗ cell, coloured.
    pub fn check(ok: bool) -> Self {
        Cell {
            text: if ok { "✓" } else { "✗" }.into(),
            class: Some(if ok { "ok" } else { "bad" }),
        }
    }
}

const STYLE: &str = "body{font-family:sans-serif;margin:2em;max-width:75em} \
table{border-collapse:collapse} td,th{border:1px solid #ccc;padding:3px 8px;text-align:left} \
.ok{color:#080;font-weight:bold} .bad{color:#b00;font-weight:bold} \
figure{display:inline-block;margin:4px;vertical-align:top} figure img{height:140px;border:1px solid #ddd} \
figcaption{font-size:80%;max-width:16em} code{font-size:90%}";

/// An HTML page under construction. Every method that takes text escapes
/// it; only [`Page::svg`] takes markup, from this crate's own drawings.
#[derive(Debug, Clone)]
pub struct Page {
    html: String,
}

impl Page {
    /// A page with this title (also its first heading).
    pub fn new(title: &str) -> Self {
        let t = escape(title);
        Page {
            html: format!(
                "<!doctype html><html><head><meta charset=\"utf-8\"><title>{t}</title><style>{STYLE}</style></head><body><h1>{t}</h1>"
            ),
        }
    }

    /// A section heading (level 2 or 3).
    pub fn heading(&mut self, level: u8, text: &str) -> &mut Self {
        let l = level.clamp(2, 6);
        let _ = write!(self.html, "<h{l}>{}</h{l}>", escape(text));
        self
    }

    /// A paragraph of text.
    pub fn paragraph(&mut self, text: &str) -> &mut Self {
        let _ = write!(self.html, "<p>{}</p>", escape(text));
        self
    }

    /// A paragraph of text followed by code (a command or a hash).
    pub fn paragraph_code(&mut self, text: &str, code: &str) -> &mut Self {
        let _ = write!(
            self.html,
            "<p>{} <code>{}</code></p>",
            escape(text),
            escape(code)
        );
        self
    }

    /// Preformatted text.
    pub fn preformatted(&mut self, text: &str) -> &mut Self {
        let _ = write!(self.html, "<pre>{}</pre>", escape(text));
        self
    }

    /// A bulleted list.
    pub fn list<S: AsRef<str>>(&mut self, items: &[S]) -> &mut Self {
        self.html.push_str("<ul>");
        for i in items {
            let _ = write!(self.html, "<li>{}</li>", escape(i.as_ref()));
        }
        self.html.push_str("</ul>");
        self
    }

    /// A table with a header row.
    pub fn table(&mut self, header: &[&str], rows: &[Vec<Cell>]) -> &mut Self {
        self.html.push_str("<table><tr>");
        for h in header {
            let _ = write!(self.html, "<th>{}</th>", escape(h));
        }
        self.html.push_str("</tr>");
        for r in rows {
            self.html.push_str("<tr>");
            for c in r {
                match c.class {
                    Some(class) => {
                        let _ = write!(self.html, "<td class=\"{class}\">{}</td>", escape(&c.text));
                    }
                    None => {
                        let _ = write!(self.html, "<td>{}</td>", escape(&c.text));
                    }
                }
            }
            self.html.push_str("</tr>");
        }
        self.html.push_str("</table>");
        self
    }

    /// A picture (a relative link, opened full size on a click) with its caption.
    pub fn figure(&mut self, src: &str, caption: &str) -> &mut Self {
        let (s, c) = (escape(src), escape(caption));
        let _ = write!(
            self.html,
            "<figure><a href=\"{s}\"><img src=\"{s}\" alt=\"{c}\"></a><figcaption>{c}</figcaption></figure>"
        );
        self
    }

    /// An SVG drawing made by this crate ([`histogram_svg`], [`route_svg`]).
    pub fn svg(&mut self, svg: &Svg) -> &mut Self {
        self.html.push_str("<div>");
        self.html.push_str(&svg.0);
        self.html.push_str("</div>");
        self
    }

    /// The finished page.
    pub fn finish(&self) -> String {
        format!("{}</body></html>\n", self.html)
    }
}

/// An SVG drawing whose texts are escaped (made only by this crate).
#[derive(Debug, Clone)]
pub struct Svg(String);

impl Svg {
    /// The SVG text (to write as a file of its own).
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

/// A histogram of `values` over [`lo`, `hi`] in `bins` bins (values outside
/// land in the end bins), with the x axis labelled `x_label` and the y axis
/// counting runs.
pub fn histogram_svg(
    values: &[f64],
    lo: f64,
    hi: f64,
    bins: usize,
    x_label: &str,
) -> Result<Svg, ReportError> {
    let bins = bins.max(1);
    let width = (hi - lo) / bins as f64;
    let mut counts = vec![0u32; bins];
    for &v in values.iter().filter(|v| v.is_finite()) {
        let b = ((v - lo) / width).floor().clamp(0.0, bins as f64 - 1.0) as usize;
        counts[b] += 1;
    }
    let top = counts.iter().copied().max().unwrap_or(0).max(1);
    let mut out = String::new();
    let err = |e: &dyn std::fmt::Display| ReportError::Chart {
        what: x_label.to_string(),
        detail: e.to_string(),
    };
    {
        let root = SVGBackend::with_string(&mut out, (480, 240)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(&e))?;
        let mut chart = ChartBuilder::on(&root)
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(45)
            .build_cartesian_2d(lo..hi, 0u32..top + 1)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_desc(x_label)
            .y_desc("runs")
            .draw()
            .map_err(|e| err(&e))?;
        chart
            .draw_series(counts.iter().enumerate().map(|(i, &c)| {
                let x0 = lo + i as f64 * width;
                Rectangle::new(
                    [(x0 + width * 0.05, 0), (x0 + width * 0.95, c)],
                    RGBColor(60, 110, 200).filled(),
                )
            }))
            .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    Ok(Svg(out))
}

/// A point on the route with what happened there.
#[derive(Debug, Clone)]
pub struct RouteMark {
    /// Floor position (x, y), metres.
    pub position: [f64; 2],
    /// What happened there (drawn as its title, shown on hover).
    pub label: String,
}

/// The site map (floor, footprints with what they are) with the robot's
/// route over it as a line and its marks as dots, metres to pixels at
/// `px_per_m`, y up.
pub fn route_svg(
    floor: [f64; 2],
    footprints: &[Footprint],
    route: &[[f64; 2]],
    marks: &[RouteMark],
    px_per_m: f64,
) -> Svg {
    let (w, h) = (floor[0] * px_per_m, floor[1] * px_per_m);
    let px = |p: [f64; 2]| (p[0] * px_per_m, h - p[1] * px_per_m);
    let mut s = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{w:.0}\" height=\"{h:.0}\" viewBox=\"0 0 {w:.0} {h:.0}\">\
<rect width=\"{w:.0}\" height=\"{h:.0}\" fill=\"#f7f7f2\" stroke=\"#999\"/>"
    );
    for f in footprints {
        let (c, sn) = (f.yaw.cos(), f.yaw.sin());
        let corners: Vec<String> = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
            .iter()
            .map(|(a, b)| {
                let (lx, ly) = (a * f.half[0], b * f.half[1]);
                let (x, y) = px([
                    f.center[0] + c * lx - sn * ly,
                    f.center[1] + sn * lx + c * ly,
                ]);
                format!("{x:.1},{y:.1}")
            })
            .collect();
        let (tx, ty) = px(f.center);
        let _ = write!(
            s,
            "<polygon points=\"{}\" fill=\"#d8d2c4\" stroke=\"#776\"><title>{w}</title></polygon>\
<text x=\"{tx:.1}\" y=\"{ty:.1}\" font-size=\"10\" text-anchor=\"middle\" font-family=\"sans-serif\">{w}</text>",
            corners.join(" "),
            w = escape(&f.what)
        );
    }
    if route.len() > 1 {
        let pts: Vec<String> = route
            .iter()
            .map(|p| {
                let (x, y) = px(*p);
                format!("{x:.1},{y:.1}")
            })
            .collect();
        let _ = write!(
            s,
            "<polyline points=\"{}\" fill=\"none\" stroke=\"#2a6fd6\" stroke-width=\"2\"/>",
            pts.join(" ")
        );
    }
    for m in marks {
        let (x, y) = px(m.position);
        let _ = write!(
            s,
            "<circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"4\" fill=\"#d62a2a\"><title>{}</title></circle>",
            escape(&m.label)
        );
    }
    s.push_str("</svg>");
    Svg(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_text_of_a_page_is_escaped() {
        let evil = "<script>alert(1)</script>";
        let mut p = Page::new(evil);
        p.heading(2, evil)
            .paragraph(evil)
            .list(&[evil])
            .table(&[evil], &[vec![Cell::from(evil), Cell::check(false)]])
            .figure(evil, evil)
            .preformatted(evil);
        let fp = Footprint {
            center: [1.0, 1.0],
            yaw: 0.0,
            half: [0.5, 0.5],
            what: evil.into(),
        };
        let mark = RouteMark {
            position: [1.0, 2.0],
            label: evil.into(),
        };
        p.svg(&route_svg(
            [4.0, 4.0],
            &[fp],
            &[[0.5, 0.5], [2.0, 2.0]],
            &[mark],
            50.0,
        ));
        let html = p.finish();
        assert!(!html.contains("<script>"), "{html}");
        assert!(html.contains("&lt;script&gt;"));
    }

    #[test]
    fn a_histogram_has_labelled_axes_and_one_bar_per_bin() {
        let svg = histogram_svg(
            &[0.5, 1.5, 1.6, 9.9, 42.0],
            0.0,
            10.0,
            10,
            "translation error (mm)",
        )
        .unwrap();
        let s = svg.as_str();
        assert!(s.starts_with("<svg") || s.contains("<svg"), "{s}");
        assert!(s.contains("translation error (mm)") && s.contains("runs"));
        // Ten bars plus the background.
        assert!(s.matches("<rect").count() >= 11, "{s}");
    }
}
