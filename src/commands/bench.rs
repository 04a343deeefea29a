//! `swarm bench`: the process pipeline's end-to-end latency beside the in-process chain.

use std::path::PathBuf;

use super::{positive_seconds, Outcome};

/// Run the process pipeline at the S300 rate and print end-to-end latency percentiles, dropped
/// scans and the in-process chain as the baseline.
#[derive(clap::Args)]
pub struct Args {
    /// Measured seconds (after 3 s of warm-up).
    #[arg(long, default_value_t = 60.0, value_parser = positive_seconds)]
    duration: f64,
    /// Run `stress-ng --cpu 2` alongside.
    #[arg(long)]
    stress: bool,
    /// Vehicle configuration (scheduling policy, priorities, CPUs).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Write the report as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Measure the pipeline a second time with `swarm record` recording every topic.
    #[arg(long)]
    record: bool,
    /// Draw the latency distributions as SVG.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Print the report as the Markdown table the docs include.
    #[arg(long)]
    markdown: bool,
    /// With `--markdown`: print the latency breakdown (where each scan's time went) instead.
    #[arg(long, requires = "markdown")]
    breakdown: bool,
    /// Draw the latency breakdown as stacked bars (SVG), of this run or of the `--from` runs.
    #[arg(long, value_name = "FILE")]
    plot_breakdown: Option<PathBuf>,
    /// Measure nothing: print the reports saved by `--json` (repeat for several runs, one row
    /// each). The docs' tables are this command's output.
    #[arg(long, value_name = "FILE", conflicts_with_all = ["stress", "config", "json", "record", "plot", "criterion"])]
    from: Vec<PathBuf>,
    /// Measure nothing: summarise what `cargo bench` measured, from criterion's estimates under
    /// this directory (`target/criterion`); save it with `--json`.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["stress", "config", "record", "plot"])]
    criterion: Option<PathBuf>,
    /// With `--criterion`: only the benches whose id contains this (repeatable).
    #[arg(long, value_name = "TEXT", requires = "criterion")]
    matching: Vec<String>,
}

pub fn run(args: Args) -> Outcome {
    use swarm::bench::{BenchReport, CriterionSummary, SavedBench};
    if let Some(dir) = &args.criterion {
        let summary = CriterionSummary::read(dir, &args.matching)?;
        print!("{}", summary.markdown());
        return super::write_json(args.json.as_deref(), &summary);
    }
    if !args.from.is_empty() {
        let (mut runs, mut summaries) = (Vec::new(), Vec::new());
        for path in &args.from {
            match SavedBench::load(path)? {
                SavedBench::Pipeline(r) => runs.push(r),
                SavedBench::Criterion(c) => summaries.push(c),
            }
        }
        if !runs.is_empty() && !summaries.is_empty() {
            return Err("--from takes pipeline runs or criterion summaries, not both in one table".into());
        }
        if let Some(path) = &args.plot_breakdown {
            BenchReport::plot_breakdown(&runs, path).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        match (args.markdown, runs.is_empty()) {
            (true, false) if args.breakdown => print!("{}", BenchReport::breakdown_markdown(&runs)),
            (true, false) => print!("{}", BenchReport::markdown(&runs)),
            (false, false) => runs.iter().for_each(|r| r.print()),
            (_, true) => summaries.iter().for_each(|c| print!("{}", c.markdown())),
        }
        return Ok(());
    }
    let config = match &args.config {
        Some(p) => Some(std::fs::read_to_string(p).map_err(|e| format!("cannot read {}: {e}", p.display()))?),
        None => None,
    };
    let options = swarm::bench::BenchOptions {
        duration: std::time::Duration::from_secs_f64(args.duration),
        stress: args.stress,
        config,
        record: args.record,
        config_name: args.config.as_ref().and_then(|p| p.file_name()).map_or(String::new(), |n| n.to_string_lossy().into_owned()),
    };
    let report = swarm::bench::run(&options)?;
    if args.markdown && args.breakdown {
        print!("{}", BenchReport::breakdown_markdown(std::slice::from_ref(&report)));
    } else if args.markdown {
        print!("{}", BenchReport::markdown(std::slice::from_ref(&report)));
    } else {
        report.print();
    }
    if let Some(path) = &args.plot {
        report.plot(path).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("latency distribution drawn into {}", path.display());
    }
    if let Some(path) = &args.plot_breakdown {
        BenchReport::plot_breakdown(std::slice::from_ref(&report), path).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("latency breakdown drawn into {}", path.display());
    }
    super::write_json(args.json.as_deref(), &report)
}
