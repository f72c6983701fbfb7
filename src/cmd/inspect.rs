//! `pcm inspect`: summarise, dump, export or plot an MCAP log — also one cut off by a crash.

use anyhow::{bail, Context};
use pcm_log::export::{csv_field, flatten, numeric, selects};
use pcm_log::{FileStatus, LogFile, LogSummary, RecordedMessage};
use serde_json::{json, Value};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Arguments of `pcm inspect`.
///
/// Without options it prints a summary: channels, schema names, message counts, rates, time
/// range, and whether the file is complete or was cut off (and at which byte). A cut-off file
/// is scanned and everything in its complete chunks is recovered.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The MCAP file.
    pub file: PathBuf,
    /// Print the messages of this topic as JSON lines (repeatable); with --csv, export it.
    #[arg(long, short = 't', value_name = "TOPIC")]
    pub topic: Vec<String>,
    /// Export the fields of the --topic (one topic) as CSV, flattened (`requested_kpa[0]`, …).
    #[arg(long, requires = "topic")]
    pub csv: bool,
    /// Plot fields over time: TOPIC.FIELD[,TOPIC.FIELD…], e.g. `/pcm/position.x,/pcm/position.z`
    /// or `/pcm/command.applied_kpa` (all six); needs -o FILE.png or FILE.svg.
    #[arg(long, value_name = "TOPIC.FIELD,...", requires = "output")]
    pub plot: Option<String>,
    /// Output file for --csv (default: stdout) or --plot (.png or .svg); written atomically.
    #[arg(long, short = 'o', value_name = "FILE")]
    pub output: Option<PathBuf>,
    /// Render the arm's scene (`/scene`: backbone, muscles, target, trail) without Foxglove:
    /// x–z and y–z projections, one column per time; needs -o FILE.png or FILE.svg.
    #[arg(long, requires = "output", conflicts_with_all = ["topic", "plot", "csv"])]
    pub scene: bool,
    /// With --scene: time(s) in seconds from the log's first message, `T` or `T1,T2,...`
    /// (the scene in force at each: the last one at or before it) [default: the last scene].
    #[arg(
        long,
        value_name = "T[,T...]",
        requires = "scene",
        allow_hyphen_values = true
    )]
    pub at: Option<String>,
    /// Print the summary as JSON.
    #[arg(long, conflicts_with_all = ["topic", "plot", "scene"])]
    pub json: bool,
    /// Exit with an error if the file was cut off (after printing what was recovered).
    #[arg(long)]
    pub require_complete: bool,
}

/// Run the subcommand.
pub fn run(args: Args) -> anyhow::Result<()> {
    let file = LogFile::open(&args.file)?;
    // One pass to learn the channels and check the whole file: a corrupt chunk fails here,
    // before anything is printed or written.
    let summary = file.summary()?;
    if args.scene {
        let out = args
            .output
            .as_deref()
            .context("--scene needs -o FILE.png|FILE.svg")?;
        scene(&file, &summary, args.at.as_deref(), out)?;
        eprintln!("wrote {}", out.display());
    } else if let Some(spec) = &args.plot {
        let out = args
            .output
            .as_deref()
            .context("--plot needs -o FILE.png|FILE.svg")?;
        plot(&file, &summary, spec, out)?;
        eprintln!("wrote {}", out.display());
    } else if args.csv {
        let [topic] = args.topic.as_slice() else {
            bail!(
                "--csv exports one topic; got {} --topic options",
                args.topic.len()
            );
        };
        check_topic(&summary, topic)?;
        match &args.output {
            Some(out) => {
                pcm_core::fsio::write_atomic(out, |w| write_csv(&file, &summary, topic, w))?;
                eprintln!("wrote {}", out.display());
            }
            None => ignore_broken_pipe(write_csv(
                &file,
                &summary,
                topic,
                &mut std::io::stdout().lock(),
            ))?,
        }
    } else if !args.topic.is_empty() {
        for t in &args.topic {
            check_topic(&summary, t)?;
        }
        let out = std::io::stdout();
        let mut w = std::io::BufWriter::new(out.lock());
        ignore_broken_pipe(write_json_lines(&file, &args.topic, &mut w).and_then(|()| w.flush()))?;
    } else if args.json {
        let mut v = serde_json::to_value(&summary)?;
        v["duration_s"] = json!(duration_s(&summary));
        let text = serde_json::to_string_pretty(&v)?;
        ignore_broken_pipe(writeln!(std::io::stdout().lock(), "{text}"))?;
    } else {
        ignore_broken_pipe(print_summary(&mut std::io::stdout().lock(), &summary))?;
    }
    if let FileStatus::CutOff { at_byte, .. } = &summary.status {
        if args.plot.is_some() || args.scene || args.csv || !args.topic.is_empty() {
            eprintln!(
                "note: {} was cut off at byte {at_byte}; output holds the {} recovered messages",
                summary.file, summary.messages
            );
        }
        if args.require_complete {
            bail!(
                "{} is not complete: cut off at byte {at_byte}",
                summary.file
            );
        }
    }
    Ok(())
}

/// `Ok` for a closed stdout (e.g. `pcm inspect … | head`).
fn ignore_broken_pipe(r: std::io::Result<()>) -> std::io::Result<()> {
    match r {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => Ok(()),
        other => other,
    }
}

fn check_topic(summary: &LogSummary, topic: &str) -> anyhow::Result<()> {
    if summary.channel(topic).is_none() {
        let known: Vec<&str> = summary.channels.iter().map(|c| c.topic.as_str()).collect();
        bail!(
            "{} has no topic {topic:?}; its topics are: {}",
            summary.file,
            if known.is_empty() {
                "(none)".to_owned()
            } else {
                known.join(", ")
            }
        );
    }
    Ok(())
}

fn duration_s(s: &LogSummary) -> Option<f64> {
    Some((s.end_ns? - s.start_ns?) as f64 * 1e-9)
}

fn print_summary(w: &mut dyn Write, s: &LogSummary) -> std::io::Result<()> {
    writeln!(w, "file:      {} ({} bytes)", s.file, s.file_len)?;
    match &s.status {
        FileStatus::Complete => writeln!(w, "status:    complete")?,
        FileStatus::CutOff {
            at_byte,
            file_len,
            reason,
        } => {
            writeln!(
                w,
                "status:    CUT OFF at byte {at_byte} of {file_len} ({reason})"
            )?;
            writeln!(w, "           recovered every message before that byte")?;
        }
    }
    if !s.library.is_empty() {
        writeln!(w, "writer:    {}", s.library)?;
    }
    for (name, kv) in &s.metadata {
        // Long or multi-line values (a whole config) in short; `--json` has them in full.
        let items: Vec<String> = kv
            .iter()
            .map(|(k, v)| {
                let lines = v.lines().count();
                if lines > 1 || v.len() > 80 {
                    format!("{k}=<{} bytes, {lines} lines; see --json>", v.len())
                } else {
                    format!("{k}={v}")
                }
            })
            .collect();
        writeln!(w, "metadata:  {name}: {}", items.join(", "))?;
    }
    match (s.start_ns, s.end_ns) {
        (Some(a), Some(b)) => writeln!(
            w,
            "time:      {a} … {b} ns (log time), duration {:.6} s",
            (b - a) as f64 * 1e-9
        )?,
        _ => writeln!(w, "time:      (no messages)")?,
    }
    writeln!(w, "messages:  {} in {} chunks", s.messages, s.chunks)?;
    let start = s.start_ns.unwrap_or(0);
    let rel = |t: Option<u64>| {
        t.map_or("-".to_owned(), |t| {
            format!("{:.3}", (t - start) as f64 * 1e-9)
        })
    };
    writeln!(
        w,
        "\n{:<18} {:<23} {:>10} {:>11} {:>10} {:>10}",
        "topic", "schema", "messages", "rate (Hz)", "first (s)", "last (s)"
    )?;
    for c in &s.channels {
        let rate = c.rate_hz.map_or("-".to_owned(), |r| format!("{r:.2}"));
        writeln!(
            w,
            "{:<18} {:<23} {:>10} {:>11} {:>10} {:>10}",
            c.topic,
            c.schema,
            c.messages,
            rate,
            rel(c.first_ns),
            rel(c.last_ns)
        )?;
    }
    Ok(())
}

/// The message's JSON, or its bytes as hex for a non-JSON channel.
fn message_value(m: &RecordedMessage) -> Result<Value, pcm_log::ReadError> {
    if m.channel.message_encoding == "json" {
        m.json()
    } else {
        Ok(json!({ "data_hex": pcm_log::channels::to_hex(&m.data) }))
    }
}

fn io_err(e: impl std::fmt::Display) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

fn write_json_lines(file: &LogFile, topics: &[String], w: &mut dyn Write) -> std::io::Result<()> {
    for m in file.messages() {
        let m = m.map_err(io_err)?;
        if !topics.iter().any(|t| t == m.topic()) {
            continue;
        }
        let line = json!({
            "topic": m.topic(),
            "log_time": m.log_time,
            "publish_time": m.publish_time,
            "sequence": m.sequence,
            "message": message_value(&m).map_err(io_err)?,
        });
        serde_json::to_writer(&mut *w, &line).map_err(io_err)?;
        w.write_all(b"\n")?;
    }
    Ok(())
}

/// The flattened rows of `topic`: (log time, fields).
type Rows = Vec<(u64, Vec<(String, Value)>)>;

fn rows(file: &LogFile, topic: &str) -> Result<Rows, pcm_log::ReadError> {
    let mut out = Vec::new();
    for m in file.messages() {
        let m = m?;
        if m.topic() != topic {
            continue;
        }
        let mut fields = Vec::new();
        flatten("", &message_value(&m)?, &mut fields);
        out.push((m.log_time, fields));
    }
    Ok(out)
}

fn write_csv(
    file: &LogFile,
    summary: &LogSummary,
    topic: &str,
    w: &mut dyn Write,
) -> std::io::Result<()> {
    let rows = rows(file, topic).map_err(io_err)?;
    // Columns in order of first appearance (metrics maps may differ between messages).
    let mut columns: Vec<String> = Vec::new();
    let mut index = std::collections::HashMap::new();
    for (_, fields) in &rows {
        for (name, _) in fields {
            if !index.contains_key(name) {
                index.insert(name.clone(), columns.len());
                columns.push(name.clone());
            }
        }
    }
    let start = summary.start_ns.unwrap_or(0);
    let header: Vec<String> = ["log_time_ns", "t_s"]
        .iter()
        .map(|s| (*s).to_owned())
        .chain(columns.iter().map(|c| csv_field(&Value::String(c.clone()))))
        .collect();
    writeln!(w, "{}", header.join(","))?;
    for (t, fields) in &rows {
        let mut cells = vec![String::new(); columns.len()];
        for (name, v) in fields {
            cells[index[name]] = csv_field(v);
        }
        writeln!(
            w,
            "{t},{:.9},{}",
            t.saturating_sub(start) as f64 * 1e-9,
            cells.join(",")
        )?;
    }
    Ok(())
}

/// One line of a plot.
struct Series {
    name: String,
    points: Vec<(f64, f64)>,
}

/// The series selected by `spec` (`TOPIC.FIELD,...`), time in s from the file's first message.
fn select_series(file: &LogFile, summary: &LogSummary, spec: &str) -> anyhow::Result<Vec<Series>> {
    let start = summary.start_ns.unwrap_or(0);
    let mut series = Vec::new();
    for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        // The topic is the longest known topic followed by '.'.
        let topic = summary
            .channels
            .iter()
            .map(|c| c.topic.as_str())
            .filter(|t| {
                item.len() > t.len() + 1 && item.starts_with(t) && item.as_bytes()[t.len()] == b'.'
            })
            .max_by_key(|t| t.len())
            .with_context(|| {
                let known: Vec<&str> = summary.channels.iter().map(|c| c.topic.as_str()).collect();
                format!(
                    "--plot {item:?}: expected TOPIC.FIELD with TOPIC one of {}",
                    known.join(", ")
                )
            })?;
        let path = &item[topic.len() + 1..];
        let rows = rows(file, topic)?;
        let mut found: Vec<Series> = Vec::new();
        for (t, fields) in &rows {
            let x = t.saturating_sub(start) as f64 * 1e-9;
            for (name, v) in fields {
                if !selects(path, name) {
                    continue;
                }
                let Some(y) = numeric(v) else { continue };
                let full = format!("{topic}.{name}");
                let s = match found.iter_mut().position(|s| s.name == full) {
                    Some(i) => &mut found[i],
                    None => {
                        found.push(Series {
                            name: full,
                            points: Vec::new(),
                        });
                        found.last_mut().context("series just pushed")?
                    }
                };
                if y.is_finite() {
                    s.points.push((x, y));
                }
            }
        }
        if found.is_empty() {
            bail!(
                "--plot {item:?}: no numeric field {path:?} in the {} messages on {topic}",
                rows.len()
            );
        }
        series.extend(found);
    }
    if series.is_empty() {
        bail!("--plot needs at least one TOPIC.FIELD");
    }
    Ok(series)
}

fn plot(file: &LogFile, summary: &LogSummary, spec: &str, out: &Path) -> anyhow::Result<()> {
    let series = select_series(file, summary, spec)?;
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    let title = format!("{} — {}", summary.file, spec);
    match ext.as_str() {
        "svg" => {
            let mut text = String::new();
            let labelled = {
                let root = plotters::prelude::SVGBackend::with_string(&mut text, SIZE);
                draw(root, &series, &title, true)
            };
            if let Err(e) = labelled {
                eprintln!("note: no usable font for labels ({e}); drawing the figure without text");
                text.clear();
                let root = plotters::prelude::SVGBackend::with_string(&mut text, SIZE);
                draw(root, &series, &title, false).map_err(anyhow::Error::msg)?;
            }
            pcm_core::fsio::write_atomic(out, |w| w.write_all(text.as_bytes()))?;
        }
        "png" => crate::paths::write_png_atomic(out, |tmp| {
            let labelled = draw(
                plotters::prelude::BitMapBackend::new(tmp, SIZE),
                &series,
                &title,
                true,
            );
            if let Err(e) = labelled {
                eprintln!("note: no usable font for labels ({e}); drawing the figure without text");
                draw(
                    plotters::prelude::BitMapBackend::new(tmp, SIZE),
                    &series,
                    &title,
                    false,
                )
                .map_err(anyhow::Error::msg)?;
            }
            Ok(())
        })?,
        _ => bail!(
            "-o {}: the plot file must end in .png or .svg",
            out.display()
        ),
    }
    Ok(())
}

const SIZE: (u32, u32) = (1200, 700);

/// `--scene`: render the `/scene` messages in force at the `--at` times (default: the last).
fn scene(file: &LogFile, summary: &LogSummary, at: Option<&str>, out: &Path) -> anyhow::Result<()> {
    use super::scene::{parse_times, pick, render, SceneFrame};
    let times = at.map(parse_times).transpose()?;
    let topic = pcm_log::ChannelId::Scene.topic();
    check_topic(summary, topic)?;
    let mut frames = Vec::new();
    for m in file.messages() {
        let m = m?;
        if m.topic() != topic {
            continue;
        }
        let u: pcm_log::SceneUpdate = serde_json::from_value(m.json()?).with_context(|| {
            format!(
                "{}: a {topic} message at log time {} ns is not a foxglove.SceneUpdate",
                summary.file, m.log_time
            )
        })?;
        frames.push(SceneFrame::from_update(m.log_time, &u));
    }
    let Some(last) = frames.last() else {
        bail!("{} has no {topic} messages to render", summary.file);
    };
    let start = summary.start_ns.unwrap_or(0);
    let chosen = match &times {
        Some(t) => {
            let end_s = summary.end_ns.unwrap_or(start).saturating_sub(start) as f64 * 1e-9;
            if let Some(bad) = t.iter().find(|&&t| t > end_s + 1e-9) {
                bail!("--at {bad}: after the log's end ({end_s:.3} s from its start)");
            }
            pick(&frames, start, t)
        }
        None => vec![last],
    };
    render(&chosen, start, out)
}

/// Draw `series` on `backend`; `labels` adds caption, axes, legend (needs a system font).
fn draw<DB: plotters::prelude::DrawingBackend>(
    backend: DB,
    series: &[Series],
    title: &str,
    labels: bool,
) -> Result<(), String> {
    use plotters::prelude::*;
    let e = |e: DrawingAreaErrorKind<DB::ErrorType>| e.to_string();
    let root = backend.into_drawing_area();
    root.fill(&WHITE).map_err(e)?;
    let pts = series.iter().flat_map(|s| s.points.iter());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    if x1 - x0 <= 0.0 {
        x1 = x0 + 1.0;
    }
    let pad = ((y1 - y0) * 0.05).max(1e-9);
    let (y0, y1) = (y0 - pad, y1 + pad);
    let mut builder = ChartBuilder::on(&root);
    builder.margin(20);
    if labels {
        builder
            .caption(title, ("sans-serif", 22))
            .x_label_area_size(45)
            .y_label_area_size(70);
    }
    let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1).map_err(e)?;
    if labels {
        chart.configure_mesh().x_desc("t (s)").draw().map_err(e)?;
    } else {
        chart
            .plotting_area()
            .draw(&Rectangle::new(
                [(x0, y0), (x1, y1)],
                ShapeStyle::from(&BLACK).stroke_width(1),
            ))
            .map_err(e)?;
    }
    for (i, s) in series.iter().enumerate() {
        let color = Palette99::pick(i).to_rgba();
        let line = chart
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(2),
            ))
            .map_err(e)?;
        if labels {
            line.label(s.name.as_str()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
            });
        }
    }
    if labels {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
    }
    root.present().map_err(e)?;
    Ok(())
}
