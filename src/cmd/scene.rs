//! The arm's Foxglove scene (`/scene`, `/tf`; `pcm_log::foxglove`) as the commands write it,
//! and its rendering without Foxglove (`pcm inspect --scene`).
//!
//! What each command draws (the entities' `shape` metadata says the same):
//! - the twin (`pcm adapt`, `pcm babble`): the twin's own state, noise-free ([`TWIN_STATE`]);
//!   the trail is the measured tip (`/pcm/position`, 0.5 mm camera noise);
//! - a surrogate (`pcm adapt --dynamics model/`): the LSTM has no shape, so the sections are
//!   the twin's static solution for the commanded pressures ([`STATIC_COMMANDED`]); the trail is
//!   the surrogate's tip;
//! - the arm (`pcm run-hw control|finetune`): the twin's static solution for the applied
//!   pressures ([`STATIC_APPLIED`]); trail and target are the measured tip and the target.

use pcm_log::{ArmScene, LogError, Logger, Trail};
use pcm_twin::ArmShape;

/// Backbone points per section in the logs (≥ 10).
pub const SCENE_POINTS: usize = pcm_twin::DEFAULT_SHAPE_POINTS;
/// `shape` metadata: the twin's state.
pub const TWIN_STATE: &str = "twin state (noise-free)";
/// `shape` metadata: the static model for the commanded pressures.
pub const STATIC_COMMANDED: &str = "twin static model for the commanded pressures";
/// `shape` metadata: the static model for the applied pressures.
pub const STATIC_APPLIED: &str = "twin static model for the applied pressures";
/// `trail` metadata: the measured tip.
pub const MEASURED_TIP: &str = "measured tip (/pcm/position)";
/// `trail` metadata: the surrogate's predicted tip.
pub const SURROGATE_TIP: &str = "surrogate tip (/pcm/position)";

/// Write one frame of the scene (`/scene` and `/tf`) at `t_ns`.
pub fn log_shape(
    log: &mut Logger,
    t_ns: u64,
    shape: &ArmShape,
    target: Option<[f64; 3]>,
    trail: &Trail,
    what: &str,
    trail_source: &str,
) -> Result<(), LogError> {
    let trail = trail.points();
    let scene = ArmScene {
        sections: [&shape.sections[0], &shape.sections[1]],
        muscles: &shape.muscles,
        tip_rotation: shape.tip_rotation,
        target,
        trail: &trail,
        shape: what,
        trail_source,
    };
    log.arm_scene(t_ns, &scene)
}

// ----- rendering (pcm inspect --scene) -----

use anyhow::{bail, Context};
use pcm_log::foxglove::SceneUpdate;
use plotters::prelude::*;
use std::path::Path;

/// One scene read back from a log, in mm.
#[derive(Debug, Clone)]
pub struct SceneFrame {
    /// Log time (ns).
    pub t_ns: u64,
    /// Section backbones.
    pub sections: [Vec<[f64; 3]>; 2],
    /// Muscle lines.
    pub muscles: Vec<Vec<[f64; 3]>>,
    /// Target.
    pub target: Option<[f64; 3]>,
    /// Trail.
    pub trail: Vec<[f64; 3]>,
    /// The sections' `shape` metadata.
    pub shape: String,
}

impl SceneFrame {
    /// From a `/scene` message (m → mm).
    pub fn from_update(t_ns: u64, u: &SceneUpdate) -> Self {
        let mm = |p: &pcm_log::foxglove::Point3| [p.x * 1e3, p.y * 1e3, p.z * 1e3];
        let line = |id: &str| -> Vec<[f64; 3]> {
            u.entity(id)
                .and_then(|e| e.lines.first())
                .map(|l| l.points.iter().map(mm).collect())
                .unwrap_or_default()
        };
        SceneFrame {
            t_ns,
            sections: [line("section1"), line("section2")],
            muscles: u
                .entity("muscles")
                .map(|e| {
                    e.lines
                        .iter()
                        .map(|l| l.points.iter().map(mm).collect())
                        .collect()
                })
                .unwrap_or_default(),
            target: u
                .entity("target")
                .and_then(|e| e.spheres.first())
                .map(|s| mm(&s.pose.position)),
            trail: line("trail"),
            shape: u
                .entity("section1")
                .and_then(|e| e.meta("shape"))
                .unwrap_or("")
                .to_owned(),
        }
    }
}

/// Parse `--at`: `T` or `T1,T2,...` in seconds from the log's first message, each finite and
/// ≥ 0.
pub fn parse_times(s: &str) -> anyhow::Result<Vec<f64>> {
    let mut out = Vec::new();
    for part in s.split(',').map(str::trim) {
        let t = part
            .parse::<f64>()
            .ok()
            .filter(|t| t.is_finite() && *t >= 0.0);
        match t {
            Some(t) => out.push(t),
            None => bail!(
                "--at {s:?}: {part:?} is not a time; expected seconds from the log's start \
                 (≥ 0), e.g. --at 1.5 or --at 0,0.5,1"
            ),
        }
    }
    Ok(out)
}

/// The frame in force at each time: the last one at or before it (the first if none is).
pub fn pick<'a>(frames: &'a [SceneFrame], start_ns: u64, times_s: &[f64]) -> Vec<&'a SceneFrame> {
    times_s
        .iter()
        .map(|&t| {
            let at = start_ns.saturating_add(pcm_log::secs_to_ns(t));
            let i = frames.partition_point(|f| f.t_ns <= at);
            &frames[i.saturating_sub(1)]
        })
        .collect()
}

/// Pixel size of one projection panel: tall, so that mm on both axes are about the same size.
const PANEL: (u32, u32) = (380, 760);

/// Render `frames` side by side, two projections per frame (x–z, then y–z), into a PNG (or
/// SVG by extension) at `out`, written atomically.
pub fn render(frames: &[&SceneFrame], start_ns: u64, out: &Path) -> anyhow::Result<()> {
    if frames.is_empty() {
        bail!("no scene to render");
    }
    let size = (2 * PANEL.0 * frames.len() as u32, PANEL.1);
    let ext = out
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
        .unwrap_or_default();
    match ext.as_str() {
        "svg" => {
            let mut text = String::new();
            {
                let root = SVGBackend::with_string(&mut text, size).into_drawing_area();
                draw(&root, frames, start_ns)?;
                root.present().context("drawing the SVG")?;
            }
            pcm_core::fsio::write_atomic(out, |w| w.write_all(text.as_bytes()))?;
        }
        "png" => crate::paths::write_png_atomic(out, |tmp| {
            let root = BitMapBackend::new(tmp, size).into_drawing_area();
            draw(&root, frames, start_ns)?;
            root.present().context("writing the PNG")?;
            Ok(())
        })?,
        _ => bail!(
            "-o {}: the scene file must end in .png or .svg",
            out.display()
        ),
    }
    Ok(())
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, plotters::coord::Shift>,
    frames: &[&SceneFrame],
    start_ns: u64,
) -> anyhow::Result<()>
where
    DB::ErrorType: 'static,
{
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| anyhow::anyhow!("drawing the scene: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    // One common range for every panel: the arm's workspace plus whatever the frames hold.
    let (mut lat, mut zlo, mut zhi) = (250.0f64, 0.0f64, 860.0f64);
    for f in frames {
        let pts = f
            .sections
            .iter()
            .chain(&f.muscles)
            .chain(std::iter::once(&f.trail))
            .flatten()
            .chain(f.target.iter());
        for p in pts {
            lat = lat.max(p[0].abs() + 20.0).max(p[1].abs() + 20.0);
            zlo = zlo.min(p[2] - 20.0);
            zhi = zhi.max(p[2] + 20.0);
        }
    }
    let cols = root.split_evenly((1, 2 * frames.len()));
    let section_colors = [RGBColor(31, 119, 180), RGBColor(255, 127, 14)];
    for (c, f) in frames.iter().enumerate() {
        for axis in [0usize, 1] {
            let first = c == 0 && axis == 0;
            let area = &cols[2 * c + axis];
            let name = ["x", "y"][axis];
            let t = (f.t_ns.saturating_sub(start_ns)) as f64 * 1e-9;
            let mut chart = ChartBuilder::on(area)
                .caption(
                    format!("t = {t:.2} s   {name}–z"),
                    ("sans-serif", 20).into_font(),
                )
                .margin(10)
                .x_label_area_size(35)
                .y_label_area_size(50)
                .build_cartesian_2d(-lat..lat, zlo..zhi)
                .map_err(err)?;
            chart
                .configure_mesh()
                .x_labels(5)
                .y_labels(10)
                .x_label_formatter(&|v| format!("{v:.0}"))
                .y_label_formatter(&|v| format!("{v:.0}"))
                .x_desc(format!("{name} (mm)"))
                .y_desc("z (mm)")
                .light_line_style(RGBColor(235, 235, 235))
                .draw()
                .map_err(err)?;
            let proj = |p: &[f64; 3]| (p[axis], p[2]);
            for m in &f.muscles {
                chart
                    .draw_series(LineSeries::new(
                        m.iter().map(proj),
                        RGBColor(150, 150, 150).stroke_width(1),
                    ))
                    .map_err(err)?;
            }
            for (j, s) in f.sections.iter().enumerate() {
                let series = chart
                    .draw_series(LineSeries::new(
                        s.iter().map(proj),
                        section_colors[j].stroke_width(3),
                    ))
                    .map_err(err)?;
                if first {
                    let col = section_colors[j];
                    series
                        .label(format!("section {}", j + 1))
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(3))
                        });
                }
            }
            let trail = chart
                .draw_series(LineSeries::new(
                    f.trail.iter().map(proj),
                    RGBColor(44, 160, 44).stroke_width(2),
                ))
                .map_err(err)?;
            if first {
                trail.label("tip trail").legend(|(x, y)| {
                    PathElement::new(
                        vec![(x, y), (x + 20, y)],
                        RGBColor(44, 160, 44).stroke_width(2),
                    )
                });
            }
            if let Some(p) = f.target {
                let s = chart
                    .draw_series(std::iter::once(Circle::new(proj(&p), 6, RED.filled())))
                    .map_err(err)?;
                if first {
                    s.label("target")
                        .legend(|(x, y)| Circle::new((x + 10, y), 5, RED.filled()));
                }
            }
            if first {
                chart
                    .configure_series_labels()
                    .position(SeriesLabelPosition::LowerRight)
                    .background_style(WHITE.mix(0.85))
                    .border_style(BLACK)
                    .draw()
                    .map_err(err)?;
            }
            if axis == 1 && !f.shape.is_empty() {
                let (_, h) = area.dim_in_pixel();
                area.draw(&Text::new(
                    f.shape.clone(),
                    (60, h as i32 - 80),
                    ("sans-serif", 13).into_font().color(&RGBColor(90, 90, 90)),
                ))
                .map_err(err)?;
            }
        }
    }
    Ok(())
}

// ----- the arm (pcm run-hw control|finetune) -----

use pcm_core::{Dynamics, DynamicsError, Position, Pressures};
use pcm_hw::watched::Watched;

/// The watched device, drawing the scene into the device's log after every reset and step:
/// the twin's static shape for the set-points the device applied (after the safety filter),
/// the measured tip's trail and the target. Otherwise it is the device unchanged.
pub struct SceneWatched {
    inner: Watched,
    twin: pcm_twin::TwinConfig,
    target: [f64; 3],
    trail: Trail,
    failed: bool,
}

impl SceneWatched {
    /// Draw `inner`'s scene with the twin `twin` as the static model.
    pub fn new(inner: Watched, twin: pcm_twin::TwinConfig, target: [f64; 3]) -> Self {
        SceneWatched {
            inner,
            twin,
            target,
            trail: Trail::default(),
            failed: false,
        }
    }

    /// Run `f` on the device (see [`Watched::with`]).
    pub fn with<R>(&self, f: impl FnOnce(&mut pcm_hw::device::Device) -> R) -> R {
        self.inner.with(f)
    }

    /// The watched device.
    pub fn into_watched(self) -> Watched {
        self.inner
    }

    fn draw(&mut self) {
        if self.failed {
            return;
        }
        let (twin, target, trail) = (&self.twin, self.target, &mut self.trail);
        let r = self.inner.with(|d| {
            let Some(rep) = d.last_report().cloned() else {
                return Ok(());
            };
            if let Some(p) = rep.position {
                trail.push(p);
            }
            let shape = twin.static_shape(&rep.applied, SCENE_POINTS);
            let t = d.t_ns();
            match d.logger() {
                Some(log) => log_shape(
                    log,
                    t,
                    &shape,
                    Some(target),
                    trail,
                    STATIC_APPLIED,
                    MEASURED_TIP,
                ),
                None => Ok(()),
            }
        });
        if let Err(e) = r {
            // The scene is a view: a failure to write it stops the drawing, not the arm.
            eprintln!("warning: the scene is no longer logged: {e}");
            self.failed = true;
        }
    }
}

impl Dynamics for SceneWatched {
    fn dt(&self) -> f64 {
        self.inner.dt()
    }
    fn p_max(&self) -> f64 {
        self.inner.p_max()
    }
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        let x = self.inner.reset(pressures, seed)?;
        self.trail.clear();
        self.draw();
        Ok(x)
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        let x = self.inner.step(command)?;
        self.draw();
        Ok(x)
    }
}
