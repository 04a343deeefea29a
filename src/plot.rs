//! SVG pictures: one ego frame of `swarm eval` (`--svg`) and the latency distribution of
//! `swarm bench` (`--plot`), drawn with `plotters` (its SVG backend only).

use std::path::Path;

use plotters::element::DashedPathElement;
use plotters::prelude::*;
use swarm_schemas::Pose2;

use crate::eval::Scene;

/// Corners of an outline (closed: the first repeated at the end).
fn outline(p: &Pose2, length: f64, width: f64) -> Vec<(f64, f64)> {
    let (s, c) = p.theta.sin_cos();
    let corner = |a: f64, b: f64| (p.x + c * a - s * b, p.y + s * a + c * b);
    let (l, w) = (length / 2.0, width / 2.0);
    vec![corner(l, w), corner(-l, w), corner(-l, -w), corner(l, -w), corner(l, w)]
}

type Failure = Box<dyn std::error::Error>;

/// Draws the chart's legend at `position` and writes the file.
fn legend_and_write<'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, SVGBackend<'a>, CT>,
    root: &DrawingArea<SVGBackend<'a>, plotters::coord::Shift>,
    position: SeriesLabelPosition,
) -> Result<(), Failure> {
    chart.configure_series_labels().position(position).background_style(WHITE.mix(0.85)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

/// Draws `scene` into an SVG file.
pub fn scene_svg(scene: &Scene, path: &Path) -> Result<(), Failure> {
    let root = SVGBackend::new(path, (900, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let h = scene.half_side;
    let mut chart = ChartBuilder::on(&root)
        .caption(&scene.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(-h..h, -h..h)?;
    chart.configure_mesh().x_desc("x (m, forward)").y_desc("y (m, left)").light_line_style(WHITE.mix(0.0)).draw()?;
    let grey = RGBColor(150, 150, 150);
    chart
        .draw_series(scene.map.iter().map(|&[x0, y0, x1, y1]| PathElement::new(vec![(x0, y0), (x1, y1)], grey.stroke_width(2))))?
        .label("map")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], grey.stroke_width(2)));
    let palette = [RGBColor(30, 30, 30), RGBColor(0, 114, 178), RGBColor(0, 158, 115), RGBColor(204, 121, 167)];
    for (scan, color) in palette.iter().enumerate() {
        let pts: Vec<_> = scene.points.iter().filter(|p| p.2.min(palette.len() - 1) == scan).collect();
        if pts.is_empty() {
            continue;
        }
        let c = *color;
        chart
            .draw_series(pts.iter().map(|p| Circle::new((p.0, p.1), 2, c.filled())))?
            .label(if scan == 0 { "ego scan".to_string() } else { format!("peer scan {scan}") })
            .legend(move |(x, y)| Circle::new((x + 8, y), 3, c.filled()));
    }
    let blue = RGBColor(86, 180, 233);
    chart
        .draw_series(scene.candidates.iter().map(|(p, l, w)| PathElement::new(outline(p, *l, *w), blue.stroke_width(1))))?
        .label("candidates")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], blue.stroke_width(1)));
    let green = RGBColor(0, 158, 115);
    chart
        .draw_series(
            scene.truths.iter().map(|(p, l, w, _)| DashedPathElement::new(outline(p, *l, *w), 4, 3, green.stroke_width(2))),
        )?
        .label("truth")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], green.stroke_width(2)));
    let orange = RGBColor(230, 159, 0);
    chart
        .draw_series(
            scene.truths.iter().filter(|t| !t.3).map(|(p, l, w, _)| Polygon::new(outline(p, *l, *w), orange.mix(0.35).filled())),
        )?
        .label("missed")
        .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], orange.mix(0.35).filled()));
    let red = RGBColor(213, 94, 0);
    chart
        .draw_series(scene.detections.iter().map(|(p, l, w)| PathElement::new(outline(p, *l, *w), red.stroke_width(3))))?
        .label("verified")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], red.stroke_width(3)));
    chart.draw_series(std::iter::once(Polygon::new(outline(&Pose2::default(), 0.5, 0.3), BLACK.filled())))?;
    legend_and_write(&mut chart, &root, SeriesLabelPosition::LowerLeft)
}

/// Draws latency distributions (µs, one curve per named sample set) as cumulative fractions.
pub fn latency_svg(title: &str, series: &[(&str, &[f64])], path: &Path) -> Result<(), Failure> {
    let root = SVGBackend::new(path, (900, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let max = series.iter().flat_map(|(_, v)| v.iter().copied()).fold(0.0, f64::max).max(1.0);
    // The tail matters: up to the largest p99.9 × 1.5 (beyond, the curves are flat at 1).
    let p999 = series
        .iter()
        .map(|(_, v)| {
            let mut v = v.to_vec();
            crate::stats::percentile(&mut v, 99.9)
        })
        .fold(0.0, f64::max);
    let x_max = (p999 * 1.5).min(max).max(1.0);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(48)
        .build_cartesian_2d(0.0..x_max, 0.0..1.0)?;
    chart.configure_mesh().x_desc("latency (µs)").y_desc("fraction of scans ≤ x").draw()?;
    let colors = [RGBColor(0, 114, 178), RGBColor(213, 94, 0), RGBColor(0, 158, 115), RGBColor(204, 121, 167)];
    for ((name, values), color) in series.iter().zip(colors.iter().cycle()) {
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let n = v.len().max(1) as f64;
        let c = *color;
        let label = {
            let mut q = v.clone();
            format!(
                "{name}: p50 {:.0} µs, p99 {:.0} µs",
                crate::stats::percentile(&mut q, 50.0),
                crate::stats::percentile(&mut q, 99.0)
            )
        };
        chart
            .draw_series(LineSeries::new(
                v.iter().enumerate().map(|(i, &x)| (x.min(x_max), (i + 1) as f64 / n)),
                c.stroke_width(2),
            ))?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], c.stroke_width(2)));
    }
    legend_and_write(&mut chart, &root, SeriesLabelPosition::LowerRight)
}

/// One stacked bar of [`breakdown_svg`]: its label and its segments `(stage, part, µs)` in order.
pub type Bar = (String, Vec<(String, String, f64)>);

/// Draws latency breakdowns as stacked horizontal bars, one per entry of `bars`: a colour per
/// stage, lighter for the waiting parts (wake-up, queued, waited) than for the work (compute,
/// send); segments wide enough are labelled with their part and time.
pub fn breakdown_svg(title: &str, bars: &[Bar], path: &Path) -> Result<(), Failure> {
    let height = 120 + 56 * bars.len() as u32;
    let root = SVGBackend::new(path, (1000, height)).into_drawing_area();
    root.fill(&WHITE)?;
    let total = |b: &Bar| b.1.iter().map(|s| s.2).sum::<f64>();
    let x_max = bars.iter().map(total).fold(1.0, f64::max) * 1.02;
    let n = bars.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(170)
        .build_cartesian_2d(0.0..x_max, 0.0..n)?;
    let labels: Vec<String> = bars.iter().map(|b| b.0.clone()).collect();
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(bars.len().max(1))
        .y_label_formatter(&|y| {
            let i = (n - y - 0.5).round();
            if i >= 0.0 && (i as usize) < labels.len() && (n - y - 0.5 - i).abs() < 0.01 {
                labels[i as usize].clone()
            } else {
                String::new()
            }
        })
        .x_desc("µs")
        .draw()?;
    let palette = [
        RGBColor(0, 114, 178),
        RGBColor(230, 159, 0),
        RGBColor(0, 158, 115),
        RGBColor(204, 121, 167),
        RGBColor(213, 94, 0),
        RGBColor(86, 180, 233),
        RGBColor(120, 120, 120),
    ];
    let mut stages: Vec<String> = Vec::new();
    for (_, segments) in bars {
        for (stage, _, _) in segments {
            if !stages.contains(stage) {
                stages.push(stage.clone());
            }
        }
    }
    let colour = |stage: &str| palette[stages.iter().position(|s| s == stage).unwrap_or(0) % palette.len()];
    for (row, (_, segments)) in bars.iter().enumerate() {
        let (top, bottom) = (n - row as f64 - 0.15, n - row as f64 - 0.85);
        let mut x = 0.0;
        for (stage, part, us) in segments {
            let waiting = matches!(part.as_str(), "wake-up" | "queued" | "waited" | "delivery");
            let c = colour(stage).mix(if waiting { 0.45 } else { 1.0 });
            chart.draw_series(std::iter::once(Rectangle::new([(x, bottom), (x + us, top)], c.filled())))?;
            if *us > x_max * 0.06 {
                let text = format!("{part} {us:.0}");
                chart.draw_series(std::iter::once(Text::new(text, (x + x_max * 0.004, top - 0.28), ("sans-serif", 11))))?;
            }
            x += us;
        }
        let end = format!("{x:.0} µs");
        chart.draw_series(std::iter::once(Text::new(end, (x + x_max * 0.004, top - 0.45), ("sans-serif", 12))))?;
    }
    for stage in &stages {
        let c = colour(stage);
        chart
            .draw_series(std::iter::once(Rectangle::new([(0.0, 0.0), (0.0, 0.0)], c.filled())))?
            .label(stage.clone())
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 16, y + 5)], c.filled()));
    }
    legend_and_write(&mut chart, &root, SeriesLabelPosition::LowerRight)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_outline_is_closed_and_turned_with_its_pose() {
        let o = outline(&Pose2::new(1.0, 2.0, std::f64::consts::FRAC_PI_2), 2.0, 1.0);
        assert_eq!(o.len(), 5);
        assert_eq!(o[0], o[4]);
        // Front-left corner of a vehicle facing +y: (1 − 0.5, 2 + 1).
        assert!((o[0].0 - 0.5).abs() < 1e-12 && (o[0].1 - 3.0).abs() < 1e-12, "{:?}", o[0]);
    }

    #[test]
    fn both_pictures_are_written_as_svg() {
        let dir = std::env::temp_dir().join(format!("swarm-plot-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let scene = Scene {
            title: "test".into(),
            half_side: 5.0,
            map: vec![[-5.0, 4.0, 5.0, 4.0]],
            points: vec![(1.0, 1.0, 0), (2.0, 1.0, 1)],
            candidates: vec![(Pose2::new(2.0, 0.0, 0.0), 1.2, 0.8)],
            detections: vec![(Pose2::new(2.0, 0.0, 0.0), 1.2, 0.8)],
            truths: vec![(Pose2::new(2.0, 0.0, 0.0), 1.2, 0.8, true), (Pose2::new(-2.0, 0.0, 0.0), 1.2, 0.8, false)],
        };
        scene_svg(&scene, &dir.join("scene.svg")).unwrap();
        let svg = std::fs::read_to_string(dir.join("scene.svg")).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("verified") && svg.contains("missed"));
        let a: Vec<f64> = (0..100).map(|i| 500.0 + i as f64).collect();
        latency_svg("latency", &[("processes", &a)], &dir.join("latency.svg")).unwrap();
        let svg = std::fs::read_to_string(dir.join("latency.svg")).unwrap();
        assert!(svg.contains("processes: p50"), "{}", &svg[..200.min(svg.len())]);
        let bar = |label: &str, k: f64| {
            let parts = [("transform", "wake-up", 20.0), ("transform", "compute", 100.0), ("detect", "compute", 400.0)];
            (label.to_string(), parts.iter().map(|(s, p, us)| (s.to_string(), p.to_string(), us * k)).collect())
        };
        breakdown_svg("breakdown", &[bar("p50", 1.0), bar("p99", 1.5)], &dir.join("breakdown.svg")).unwrap();
        let svg = std::fs::read_to_string(dir.join("breakdown.svg")).unwrap();
        assert!(svg.contains("compute 400") && svg.contains("compute 600") && svg.contains("780 µs"), "{svg}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
