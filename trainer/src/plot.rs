//! `forage-train plot RUN`: the learning curves of a run's `progress.csv` as one PNG, four
//! panels against decisions: success rate, mean return, curriculum distance and decisions/s.

use std::path::{Path, PathBuf};

use plotters::prelude::*;

/// Why a plot could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The CSV could not be read.
    #[error("{path}: {source}")]
    Csv {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        source: csv::Error,
    },
    /// A column the plot needs is missing.
    #[error("{path}: no column {column:?} (expected a progress.csv written by forage-train)")]
    Column {
        /// The file.
        path: PathBuf,
        /// The column.
        column: &'static str,
    },
    /// Nothing to draw.
    #[error("{0}: no rows yet (the first line is written after the first update)")]
    Empty(PathBuf),
    /// No font for the labels.
    #[error(
        "no font for the labels: tried {tried}; install one (Debian/Ubuntu: apt-get install \
         fonts-dejavu-core) or pass --font FILE.ttf"
    )]
    NoFont {
        /// The paths tried.
        tried: String,
    },
    /// The font file is not a font.
    #[error("{0}: not a TrueType or OpenType font")]
    BadFont(PathBuf),
    /// Drawing or writing the PNG failed.
    #[error("drawing {path}: {reason}")]
    Draw {
        /// The PNG.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// Where fonts usually are, tried in order when no font is given.
pub const FONT_CANDIDATES: &[&str] = &[
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/System/Library/Fonts/Supplemental/Arial.ttf",
    "/Library/Fonts/Arial.ttf",
];

/// The panels: column, title.
const PANELS: [(&str, &str); 4] = [
    ("success_rate", "success rate (last 100 episodes)"),
    ("mean_return", "mean return (last 100 episodes)"),
    ("curriculum_distance", "curriculum distance"),
    ("steps_per_second", "decisions per second"),
];

/// `(step, value)` series of each panel, NaN rows left out.
fn read(path: &Path) -> Result<Vec<Vec<(f64, f64)>>, PlotError> {
    let csv_err = |source| PlotError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut reader = csv::Reader::from_path(path).map_err(csv_err)?;
    let headers = reader.headers().map_err(csv_err)?.clone();
    let column = |name: &'static str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or(PlotError::Column {
                path: path.to_path_buf(),
                column: name,
            })
    };
    let step = column("step")?;
    let columns: Vec<usize> = PANELS
        .iter()
        .map(|(name, _)| column(name))
        .collect::<Result<_, _>>()?;
    let mut series = vec![Vec::new(); PANELS.len()];
    for record in reader.records() {
        let record = record.map_err(csv_err)?;
        let value = |i: usize| record.get(i).and_then(|v| v.parse::<f64>().ok());
        let Some(x) = value(step) else { continue };
        for (s, &c) in series.iter_mut().zip(&columns) {
            if let Some(y) = value(c).filter(|y| y.is_finite()) {
                s.push((x, y));
            }
        }
    }
    if series.iter().all(Vec::is_empty) {
        return Err(PlotError::Empty(path.to_path_buf()));
    }
    Ok(series)
}

/// Registers the font at `font`, or the first of [`FONT_CANDIDATES`] that exists.
fn load_font(font: Option<&Path>) -> Result<(), PlotError> {
    let path = match font {
        Some(p) => p.to_path_buf(),
        None => FONT_CANDIDATES
            .iter()
            .map(PathBuf::from)
            .find(|p| p.is_file())
            .ok_or_else(|| PlotError::NoFont {
                tried: FONT_CANDIDATES.join(", "),
            })?,
    };
    let bytes = std::fs::read(&path).map_err(|_| PlotError::BadFont(path.clone()))?;
    // plotters keeps fonts for the life of the process.
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| PlotError::BadFont(path))
}

/// Draws `csv` (a run's progress.csv) into `png`, 1200×800, labelled with `title`.
pub fn plot(csv: &Path, png: &Path, title: &str, font: Option<&Path>) -> Result<(), PlotError> {
    let series = read(csv)?;
    load_font(font)?;
    let (w, h) = (1200u32, 800u32);
    let mut pixels = vec![0u8; (w * h * 3) as usize];
    let draw_err = |e: &dyn std::fmt::Display| PlotError::Draw {
        path: png.to_path_buf(),
        reason: e.to_string(),
    };
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(&e))?;
        let root = root
            .titled(title, ("sans-serif", 24))
            .map_err(|e| draw_err(&e))?;
        let x_max = series.iter().flatten().map(|p| p.0).fold(1.0, f64::max);
        for (area, (points, (_, caption))) in root
            .split_evenly((2, 2))
            .iter()
            .zip(series.iter().zip(PANELS))
        {
            let (lo, hi) = points
                .iter()
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p.1), hi.max(p.1))
                });
            let (lo, hi) = if lo.is_finite() { (lo, hi) } else { (0.0, 1.0) };
            let pad = ((hi - lo) * 0.05).max(1e-3);
            let mut chart = ChartBuilder::on(area)
                .caption(caption, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(32)
                .y_label_area_size(56)
                .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
                .map_err(|e| draw_err(&e))?;
            chart
                .configure_mesh()
                .x_desc("decisions")
                .x_label_formatter(&|x| format!("{:.0}k", x / 1000.0))
                .label_style(("sans-serif", 13))
                .draw()
                .map_err(|e| draw_err(&e))?;
            chart
                .draw_series(LineSeries::new(
                    points.iter().copied(),
                    BLUE.stroke_width(2),
                ))
                .map_err(|e| draw_err(&e))?;
        }
        root.present().map_err(|e| draw_err(&e))?;
    }
    image::RgbImage::from_raw(w, h, pixels)
        .expect("the buffer is w·h·3 bytes")
        .save(png)
        .map_err(|e| draw_err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("forage-plot-{name}-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn draws_the_four_curves_into_a_png() {
        if !FONT_CANDIDATES.iter().any(|p| Path::new(p).is_file()) {
            eprintln!("no font installed; .ci/setup installs fonts-dejavu-core");
        }
        let d = dir("ok");
        let csv = d.join("progress.csv");
        let mut text =
            String::from("step,steps_per_second,mean_return,success_rate,curriculum_distance\n");
        text += "512,400,NaN,NaN,1.0\n";
        for i in 2..50 {
            text += &format!(
                "{},{},{},{},{}\n",
                i * 512,
                400 + i,
                i as f64 * 0.3 - 5.0,
                i as f64 / 50.0,
                1.0 + i as f64 * 0.05
            );
        }
        std::fs::write(&csv, text).unwrap();
        let png = d.join("curves.png");
        plot(&csv, &png, "test run", None).unwrap();
        let img = image::open(&png).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (1200, 800));
        // The blue curves are drawn.
        let blue = img.pixels().filter(|p| p.0 == [0, 0, 255]).count();
        assert!(blue > 500, "{blue} blue pixels");
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn refuses_a_foreign_csv_and_an_empty_one_by_name() {
        let d = dir("bad");
        let csv = d.join("progress.csv");
        std::fs::write(&csv, "a,b\n1,2\n").unwrap();
        let err = plot(&csv, &d.join("x.png"), "t", None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("no column \"step\""), "{err}");
        std::fs::write(
            &csv,
            "step,steps_per_second,mean_return,success_rate,curriculum_distance\n",
        )
        .unwrap();
        let err = plot(&csv, &d.join("x.png"), "t", None)
            .unwrap_err()
            .to_string();
        assert!(err.contains("no rows yet"), "{err}");
        let _ = std::fs::remove_dir_all(&d);
    }
}
