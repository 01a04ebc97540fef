//! A figure's canvas: an RGB bitmap written out as PNG, its text drawn from the DejaVu Sans
//! font built into the binary (`learner/assets`), so that figures need no system font
//! library (fontconfig, freetype).
//!
//! Text goes through ab_glyph here rather than plotters' own ab_glyph text, which places
//! each glyph without its side bearing and so spaces letters unevenly ("wi th"). Sizes
//! follow plotters' ab_glyph metrics, which plotters uses to lay out legends and labels.

use super::StudyError;
use crate::rundir::write_file;
use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters_backend::text_anchor::{HPos, VPos};
use plotters_backend::{
    BackendColor, BackendCoord, BackendStyle, BackendTextStyle, DrawingErrorKind,
};
use plotters_bitmap::BitMapBackendError;
use std::path::Path;
use std::sync::OnceLock;

/// The font of every figure's text.
const FONT: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
/// The family name the charts ask for.
pub const FAMILY: &str = "sans-serif";
/// Where the baseline sits in a line's layout box, from its top (as plotters' ttf text).
const BASELINE: f32 = 0.76;

/// A drawing area of a figure.
pub type Canvas<'a> = DrawingArea<Figure<'a>, Shift>;

/// The parsed font, or None when the built-in bytes do not parse (never, for the file
/// shipped; checked at the first figure).
fn font() -> Option<&'static FontRef<'static>> {
    static FONT_REF: OnceLock<Option<FontRef<'static>>> = OnceLock::new();
    FONT_REF
        .get_or_init(|| {
            let parsed = FontRef::try_from_slice(FONT).ok()?;
            // plotters lays out legends with its own copy of the font's metrics.
            plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).ok()?;
            Some(parsed)
        })
        .as_ref()
}

/// plotters' bitmap backend with text drawn by [`Figure::draw_text`].
pub struct Figure<'a> {
    bitmap: BitMapBackend<'a>,
    font: &'static FontRef<'static>,
}

impl DrawingBackend for Figure<'_> {
    type ErrorType = BitMapBackendError;

    fn get_size(&self) -> (u32, u32) {
        self.bitmap.get_size()
    }

    fn ensure_prepared(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.bitmap.ensure_prepared()
    }

    fn present(&mut self) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.bitmap.present()
    }

    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.bitmap.draw_pixel(point, color)
    }

    fn draw_line<S: BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.bitmap.draw_line(from, to, style)
    }

    fn draw_rect<S: BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.bitmap.draw_rect(upper_left, bottom_right, style, fill)
    }

    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        self.bitmap.blit_bitmap(pos, size, src)
    }

    /// Each glyph at the pen position plus its own bearing, kerned, anchored and rotated
    /// as plotters' default text drawing does.
    fn draw_text<S: BackendTextStyle>(
        &mut self,
        text: &str,
        style: &S,
        pos: BackendCoord,
    ) -> Result<(), DrawingErrorKind<Self::ErrorType>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let ((min_x, min_y), (max_x, max_y)) = style
            .layout_box(text)
            .map_err(|e| DrawingErrorKind::FontError(Box::new(e)))?;
        let (width, height) = (max_x - min_x, max_y - min_y);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let turn = style.transform();
        let (w, h) = self.get_size();
        let scaled = self.font.as_scaled(PxScale::from(style.size() as f32));
        let baseline = BASELINE * height as f32;
        let (mut pen, mut prev) = (0f32, None);
        for c in text.chars() {
            let id = scaled.glyph_id(c);
            if let Some(p) = prev {
                pen += scaled.kern(p, id);
            }
            let glyph = id.with_scale_and_position(scaled.scale(), point(pen, baseline));
            if let Some(outline) = self.font.outline_glyph(glyph) {
                let bounds = outline.px_bounds();
                let mut drawn = Ok(());
                outline.draw(|gx, gy, coverage| {
                    let x = bounds.min.x as i32 + gx as i32 + dx - min_x;
                    let y = bounds.min.y as i32 + gy as i32 + dy - min_y;
                    let (x, y) = turn.transform(x, y);
                    let (x, y) = (pos.0 + x, pos.1 + y);
                    let inside = x >= 0 && y >= 0 && x < w as i32 && y < h as i32;
                    if inside && drawn.is_ok() {
                        drawn = self.bitmap.draw_pixel((x, y), color.mix(coverage.into()));
                    }
                });
                drawn?;
            }
            pen += scaled.h_advance(id);
            prev = Some(id);
        }
        Ok(())
    }
}

/// A plotting failure of the figure at `path`.
pub fn draw_err<E: std::fmt::Display>(path: &Path) -> impl Fn(E) -> StudyError + '_ {
    move |e| StudyError::Plot {
        path: path.to_path_buf(),
        msg: e.to_string(),
    }
}

/// Draws a `size` figure with `draw` on a white canvas and writes it to `path` as PNG.
pub fn render(
    path: &Path,
    size: (u32, u32),
    draw: impl FnOnce(&Canvas<'_>) -> Result<(), StudyError>,
) -> Result<(), StudyError> {
    let font = font().ok_or_else(|| draw_err(path)("the built-in font does not parse"))?;
    let len = (size.0 as usize)
        .checked_mul(size.1 as usize)
        .and_then(|n| n.checked_mul(3))
        .ok_or_else(|| draw_err(path)(format!("a {}x{} figure is too large", size.0, size.1)))?;
    let mut rgb = vec![0u8; len];
    {
        let figure = Figure {
            bitmap: BitMapBackend::with_buffer(&mut rgb, size),
            font,
        };
        let root = figure.into_drawing_area();
        root.fill(&WHITE).map_err(draw_err(path))?;
        draw(&root)?;
        root.present().map_err(draw_err(path))?;
    }
    let mut png = Vec::new();
    let mut encoder = png::Encoder::new(&mut png, size.0, size.1);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder
        .write_header()
        .and_then(|mut w| w.write_image_data(&rgb))
        .map_err(draw_err(path))?;
    Ok(write_file(path, png)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The first column of each run of columns with ink in an RGB buffer `width` wide.
    fn ink_starts(rgb: &[u8], width: usize) -> Vec<usize> {
        let inked: Vec<bool> = (0..width)
            .map(|x| rgb.chunks(width * 3).any(|row| row[x * 3] < 128))
            .collect();
        (0..width)
            .filter(|&x| inked[x] && (x == 0 || !inked[x - 1]))
            .collect()
    }

    #[test]
    fn each_glyph_starts_at_its_pen_position_plus_its_own_bearing() {
        let font = font().expect("the built-in font parses");
        let (width, height, size) = (240usize, 80usize, 48.0);
        let mut rgb = vec![255u8; width * height * 3];
        {
            let figure = Figure {
                bitmap: BitMapBackend::with_buffer(&mut rgb, (width as u32, height as u32)),
                font,
            };
            let root = figure.into_drawing_area();
            let style = (FAMILY, size).into_font().color(&BLACK);
            root.draw_text("wi", &style, (10, 10)).expect("drawn");
        }
        let scaled = font.as_scaled(PxScale::from(size as f32));
        let (w, i) = (scaled.glyph_id('w'), scaled.glyph_id('i'));
        let ink_x = |id: ab_glyph::GlyphId, pen: f32| {
            let glyph = id.with_scale_and_position(scaled.scale(), point(pen, 0.0));
            font.outline_glyph(glyph)
                .expect("an outline")
                .px_bounds()
                .min
                .x as i64
        };
        let pen_i = scaled.h_advance(w) + scaled.kern(w, i);
        let expected = ink_x(i, pen_i) - ink_x(w, 0.0);
        let starts = ink_starts(&rgb, width);
        assert_eq!(starts.len(), 2, "the ink of w, then of i: {starts:?}");
        assert_eq!((starts[1] - starts[0]) as i64, expected, "{starts:?}");
    }

    #[test]
    fn a_figure_is_written_as_a_png_of_its_size() {
        let dir = std::env::temp_dir().join(format!("canvas-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("scratch dir");
        let path = dir.join("figure.png");
        render(&path, (120, 50), |root| {
            root.draw_text("ok", &(FAMILY, 30).into_font().color(&BLACK), (5, 5))
                .map_err(draw_err(&path))
        })
        .expect("rendered");
        let file = std::fs::File::open(&path).expect("the PNG exists");
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .expect("a PNG");
        let mut rgb = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut rgb).expect("its pixels");
        assert_eq!((info.width, info.height), (120, 50));
        assert!(rgb.iter().any(|&v| v < 128), "the text has ink");
        assert!(
            rgb[..3].iter().all(|&v| v == 255),
            "the background is white"
        );
        std::fs::remove_dir_all(&dir).expect("removed");
    }
}
