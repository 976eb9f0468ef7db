//! `rpin`: the sandbox, the model and the evaluation from the command line. Each subcommand is
//! a thin wrapper over a library function; any error prints one line and exits 2.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use burn::tensor::Device;
use clap::{Args, Parser, Subcommand};
use rpin::cli::{positive_f32, u64_in, usize_in, Config, Parity, Setup};
use rpin::device::DeviceSpec;
use rpin::io::{err as io_err, write_png};
use rpin::model::{Rpin, RpinConfig};
use rpin::sim::simb::SimbConfig;

#[derive(Parser)]
#[command(
    name = "rpin",
    about = "Region Proposal Interaction Networks (RPIN) tools"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Generate simulated datasets.
    #[command(subcommand)]
    Sim(SimCmd),
    /// Render frames as PNG.
    #[command(subcommand)]
    Render(RenderCmd),
    /// Benchmarks.
    #[command(subcommand)]
    Bench(BenchCmd),
    /// Model facts.
    #[command(subcommand)]
    Model(ModelCmd),
    /// Compare the PHYRE sandbox's statuses with PHYRE's Box2D labels.
    PhyreAgree {
        /// A labels file in the format of PHYRE's labels_dev.json.
        #[arg(long)]
        labels: PathBuf,
        /// Only templates whose number is even or odd (held-out checks).
        #[arg(long, value_enum)]
        templates: Option<Parity>,
        /// Box2D trajectories (trajectories.json format): also report the position error of
        /// the dynamic bodies after 1, 3 and 10 s. May be repeated.
        #[arg(long)]
        trajectories: Vec<PathBuf>,
        /// Print every disagreeing (task, action) and every trajectory's errors.
        #[arg(long)]
        verbose: bool,
        /// A sandbox setting NAME=VALUE instead of its default (a `SimParams` field, e.g.
        /// velocity_iterations=30). May be repeated.
        #[arg(long = "sim", value_parser = rpin::cli::sim_setting)]
        sim: Vec<(String, String)>,
    },
    /// Check the port against an official parity fixture folder.
    Parity {
        dir: PathBuf,
        /// cpu (burn-flex), wgpu[:N] (needs the `wgpu` feature; lavapipe gives a CPU Vulkan
        /// adapter where no GPU is present) or tch.
        #[arg(long, default_value = "cpu")]
        device: DeviceSpec,
        /// Tolerance (1e-4 on the CPU; GPU kernels sum in other orders), in (0, 1].
        #[arg(long, default_value_t = 1e-4, value_parser = positive_f32::<1>, allow_negative_numbers = true)]
        tolerance: f32,
        /// Check one training step's gradients and BatchNorm statistics (grads.safetensors).
        #[arg(long, conflicts_with = "steps")]
        grads: bool,
        /// Check three training steps with Adam and the schedule (steps.safetensors).
        #[arg(long)]
        steps: bool,
    },
    /// Plan with the model (SimB: Target State and Hitting; PHYRE: AUCCESS of the classifier's
    /// ranking).
    Plan(PlanArgs),
    /// The paper's prediction tables for trained weights.
    Eval(EvalArgs),
}

#[derive(Args)]
struct PlanArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// SimB tasks per table row; PHYRE fold-0 test tasks (spread evenly over the 500), 1 to
    /// 1000.
    #[arg(long, default_value_t = 20, value_parser = usize_in::<1, 1000>)]
    tasks: usize,
    #[arg(long, default_value_t = 4000)]
    seed: u64,
    /// PHYRE: ball_within_template (PHYRE-W) or ball_cross_template (PHYRE-C).
    #[arg(long, value_enum, default_value = "ball_within_template")]
    setup: Setup,
    /// PHYRE: candidate actions ranked per task (the first valid ones of PHYRE's 10k), 1 to
    /// 10000.
    #[arg(long, default_value_t = 200, value_parser = usize_in::<1, 10000>)]
    candidates: usize,
    /// PHYRE: simulator attempts per task (AUCCESS uses 100), 1 to 10000.
    #[arg(long, default_value_t = 100, value_parser = usize_in::<1, 10000>)]
    attempts: usize,
    /// Samples per forward pass, 1 to 1024.
    #[arg(long, default_value_t = 50, value_parser = usize_in::<1, 1024>)]
    batch: usize,
    /// PHYRE: save each task's result to this JSON-lines file as it finishes.
    #[arg(long)]
    results: Option<PathBuf>,
    /// PHYRE: continue the run saved in --results, skipping the tasks it holds.
    #[arg(long, requires = "results")]
    resume: bool,
}

#[derive(Args)]
struct EvalArgs {
    #[command(flatten)]
    model: ModelArgs,
    /// PHYRE: ball_within_template (PHYRE-W) or ball_cross_template (PHYRE-C).
    #[arg(long, value_enum, default_value = "ball_within_template")]
    setup: Setup,
    /// PHYRE: fold-0 test tasks simulated (0: all 500).
    #[arg(long, default_value_t = 100, value_parser = usize_in::<0, 500>)]
    tasks: usize,
    /// PHYRE: where the simulated test samples are cached.
    #[arg(long, default_value = "runs/data")]
    cache: PathBuf,
    /// Test videos (the paper protocol uses 1,000), 1 to 100000.
    #[arg(long, default_value_t = 1000, value_parser = usize_in::<1, 100000>)]
    videos: usize,
    /// Windows per test video, 1 to 100.
    #[arg(long, default_value_t = 1, value_parser = usize_in::<1, 100>)]
    per_video: usize,
    /// Samples per forward pass, 1 to 1024.
    #[arg(long, default_value_t = 50, value_parser = usize_in::<1, 1024>)]
    batch: usize,
    /// SimB: T of the [0, T] and [T, 2T] columns (the paper's 20, whatever horizon the
    /// weights were trained with), 1 to 1000.
    #[arg(long, default_value_t = 20, value_parser = usize_in::<1, 1000>)]
    horizon: usize,
}

/// The trained model that `eval` and `plan` run.
#[derive(Args)]
struct ModelArgs {
    /// simb (SimB and SimB-5 tables, billiard planning) or phyre (PHYRE tables and planning, with
    /// any PHYRE weights that have a success classifier): what an official state dict without
    /// rpin's config is read as.
    #[arg(long, value_enum, default_value = "simb")]
    config: Config,
    /// rpin or official weights (.safetensors or .pth).
    #[arg(long)]
    weights: PathBuf,
    /// cpu (burn-flex, default), wgpu[:N] (the `wgpu` feature) or tch (the `tch` feature).
    #[arg(long, default_value = "cpu")]
    device: DeviceSpec,
}

impl ModelArgs {
    fn load(&self) -> Result<(Rpin, Device), String> {
        let device = rpin::device::open(self.device)?;
        let model = load_weights(&self.weights, &self.config.preset(), &device)?;
        Ok((model, device))
    }
}

#[derive(Args)]
struct TableArgs {
    /// Number of balls (radius 2 each).
    #[arg(long, default_value_t = 3, value_parser = usize_in::<1, 64>)]
    balls: usize,
    /// Frames per video (frame 0 included), 1 to 10000.
    #[arg(long, default_value_t = 100, value_parser = usize_in::<1, 10000>)]
    frames: usize,
}

impl TableArgs {
    fn config(&self) -> SimbConfig {
        let mut cfg = SimbConfig::with_balls(self.balls);
        cfg.frames = self.frames;
        cfg
    }
}

#[derive(Subcommand)]
enum SimCmd {
    /// SimB billiard videos as JSON (positions and velocities per frame and ball).
    Simb {
        /// 1 to 100000 (about 10 kB of JSON each at the default size).
        #[arg(long, value_parser = usize_in::<1, 100000>)]
        videos: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        table: TableArgs,
    },
}

#[derive(Subcommand)]
enum RenderCmd {
    /// One frame of the SimB video generated from a seed.
    Simb {
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long, default_value_t = 0, value_parser = usize_in::<0, 10000>)]
        frame: usize,
        #[arg(long)]
        out: PathBuf,
        /// Render at this many times the table resolution, 1 to 64.
        #[arg(long, default_value_t = 1, value_parser = usize_in::<1, 64>)]
        scale: usize,
        #[command(flatten)]
        table: TableArgs,
    },
    /// A PHYRE task frame (256x256, upright) with an optional red-ball action.
    Phyre {
        #[arg(long)]
        task: String,
        /// Action "X,Y,R" in [0,1]^3 (omit for the scene without a ball).
        #[arg(long, allow_hyphen_values = true, value_parser = rpin::cli::action)]
        action: Option<rpin::sim::phyre::Action>,
        /// Frame at 1 fps (frame k is the state after 60k+1 steps); omit for the initial scene.
        #[arg(long, value_parser = usize_in::<0, 1000>)]
        frame: Option<usize>,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand)]
enum BenchCmd {
    /// Sandbox speed on one core: SimB videos/s and PHYRE actions/s.
    Sim {
        /// Seconds per sandbox, in (0, 3600].
        #[arg(long, default_value_t = 3.0, value_parser = rpin::cli::positive::<3600>, allow_negative_numbers = true)]
        secs: f64,
        /// A PHYRE sandbox setting NAME=VALUE instead of its default. May be repeated.
        #[arg(long = "sim", value_parser = rpin::cli::sim_setting)]
        sim: Vec<(String, String)>,
    },
    /// Batch-1 prediction timings for SimB (k=4, T=20) and PHYRE (k=1, T=10).
    Model {
        #[arg(long, default_value_t = 10, value_parser = usize_in::<1, 10000>)]
        reps: usize,
        /// cpu (burn-flex, default), wgpu[:N] (the `wgpu` feature) or tch (the `tch` feature).
        #[arg(long, default_value = "cpu")]
        device: DeviceSpec,
    },
    /// Training samples per second, with the time per phase.
    Train {
        #[arg(long, value_enum, default_value = "simb")]
        config: Config,
        /// 1 to 1024.
        #[arg(long, default_value_t = 32, value_parser = usize_in::<1, 1024>)]
        batch: usize,
        /// 1 to 10000.
        #[arg(long, default_value_t = 5, value_parser = u64_in::<1, 10000>)]
        steps: u64,
        /// cpu (burn-flex, default), wgpu[:N] (the `wgpu` feature) or tch (the `tch` feature).
        #[arg(long, default_value = "cpu")]
        device: DeviceSpec,
        /// CPU threads, 1 to 1024 (default: all cores): as `train`, one single-threaded
        /// replica each, sharing BatchNorm statistics.
        #[arg(long, value_parser = usize_in::<1, 1024>)]
        threads: Option<usize>,
    },
}

#[derive(Subcommand)]
enum ModelCmd {
    /// Parameter counts of a configuration.
    Info {
        /// simb, phyre, phyre-plan, simb-small or phyre-small.
        #[arg(long, value_enum, default_value = "simb")]
        config: Config,
    },
    /// The learning-curve picture: error and AUCCESS against training samples for the runs and
    /// results a manifest names, with the paper's and the baselines'.
    Curve {
        #[arg(long, default_value = "weights/learning-curve.json")]
        manifest: PathBuf,
        #[arg(long, default_value = "weights/learning-curve.png")]
        out: PathBuf,
    },
    /// Turn a training checkpoint into a weights file (config stored inside). Given an rpin
    /// weights file instead, rewrites it in the current format (with the checksum of its
    /// tensor data), tensor values unchanged.
    Export {
        #[arg(long)]
        checkpoint: PathBuf,
        #[arg(long)]
        out: PathBuf,
        /// Store every tensor as float16 (rounded to nearest, ties to even): the page's
        /// half-size copy.
        #[arg(long)]
        f16: bool,
    },
}

fn run(cli: Cli) -> Result<ExitCode, String> {
    match cli.cmd {
        Cmd::Sim(SimCmd::Simb {
            videos,
            seed,
            out,
            table,
        }) => {
            let cfg = table.config();
            cfg.validate().map_err(|e| e.to_string())?;
            rpin::io::write_with(&out, |w| {
                rpin::data::simb::write_json(w, &cfg, videos, seed).map_err(|e| e.to_string())
            })?;
        }
        Cmd::Render(RenderCmd::Simb {
            seed,
            frame,
            out,
            scale,
            table,
        }) => {
            let img = rpin::data::simb::video_frame(&table.config(), seed, frame, scale)
                .map_err(|e| e.to_string())?;
            write_png(&out, &img.data, img.width, img.height)?;
        }
        Cmd::Render(RenderCmd::Phyre {
            task,
            action,
            frame,
            out,
        }) => {
            let bodies = rpin::data::phyre::task_frame_bodies(&task, action, frame)
                .map_err(|e| e.to_string())?;
            let side = rpin::sim::phyre::SCENE_SIZE as u32;
            write_png(
                &out,
                &rpin::render::phyre::render_scene(&bodies),
                side,
                side,
            )?;
        }
        Cmd::PhyreAgree {
            labels,
            templates,
            trajectories,
            verbose,
            sim,
        } => {
            use rpin::eval::agree;
            let bytes = rpin::io::read(&labels)?;
            let mut l = agree::parse_labels(&String::from_utf8_lossy(&bytes))
                .map_err(|e| io_err(&labels, e))?;
            if let Some(sel) = templates {
                l.retain_templates(sel == Parity::Even);
            }
            if l.tasks.values().all(|v| v.is_empty()) {
                return Err(format!(
                    "{}: no labelled actions{}: nothing to compare",
                    labels.display(),
                    templates.map_or(String::new(), |t| format!(" in {t:?} templates")
                        .to_lowercase())
                ));
            }
            let traj = trajectories
                .iter()
                .map(|p| {
                    let b = rpin::io::read(p)?;
                    agree::parse_trajectories(&String::from_utf8_lossy(&b))
                        .map_err(|e| io_err(p, e))
                })
                .collect::<Result<Vec<_>, String>>()?;
            let tasks = rpin::sim::phyre::load_tasks().map_err(|e| e.to_string())?;
            for (t, p) in traj.iter().zip(&trajectories) {
                agree::check_trajectories(tasks, t).map_err(|e| io_err(p, e))?;
            }
            let params = rpin::cli::sim_params(&sim)?;
            print_sim_settings(&sim);
            let res = agree::agree_all(tasks, &l, &params).map_err(|e| e.to_string())?;
            if verbose {
                for r in &res {
                    if !r.disagreements.is_empty() {
                        println!("{} disagree {:?}", r.task_id, r.disagreements);
                    }
                }
            }
            for (t, p) in traj.iter().zip(&trajectories) {
                let errs = agree::trajectory_errors(tasks, t, &params).map_err(|e| io_err(p, e))?;
                if verbose {
                    for e in &errs {
                        println!("{e}");
                    }
                }
                println!(
                    "{}: {}",
                    p.display(),
                    agree::trajectory_line(&agree::summarize(&errs))
                );
            }
            println!("{}", agree::report(&res));
        }
        Cmd::Bench(BenchCmd::Sim { secs, sim }) => {
            let params = rpin::cli::sim_params(&sim)?;
            print_sim_settings(&sim);
            println!(
                "simb_videos_per_s {:.1}",
                rpin::bench::simb_videos_per_sec(secs)
            );
            let r = rpin::bench::phyre::bench_sim(1000, &params).map_err(|e| e.to_string())?;
            println!("{r}");
        }
        Cmd::Bench(BenchCmd::Model { reps, device }) => {
            let device = rpin::device::open(device)?;
            for (cfg, steps) in rpin::bench::model_benchmarks() {
                let t = rpin::bench::model_times(&cfg, steps, reps, &device)?;
                println!(
                    "{}: backbone_ms {:.2} rollout_step_ms {:.2} rollout_ms {:.2} (T={steps}, batch 1)",
                    cfg.name, t.backbone_ms, t.step_ms, t.rollout_ms
                );
            }
        }
        Cmd::Bench(BenchCmd::Train {
            config,
            batch,
            steps,
            device,
            threads,
        }) => {
            if let Some(n) = threads {
                // As `train --threads`: one device computes on this many threads.
                let _ = rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build_global();
            }
            let devices = rpin::device::training_devices(device, threads, batch);
            let device = rpin::device::open(device)?;
            let cfg = config.preset();
            let t = rpin::bench::train_times(&cfg, batch, steps, &device, devices.len())?;
            match t.backward_ms {
                Some(backward) => println!(
                    "per step (median): data {:.1} ms, forward+loss {:.1} ms, backward {:.1} ms, adam {:.1} ms",
                    t.data_ms, t.forward_ms, backward, t.optim_ms
                ),
                None => println!(
                    "per step (median): data {:.1} ms, forward+loss+backward+adam on {} single-threaded replicas {:.1} ms",
                    t.data_ms, devices.len(), t.forward_ms
                ),
            }
            println!(
                "train {} batch {batch}: samples_per_s {:.2}",
                cfg.name, t.samples_per_s
            );
        }
        Cmd::Model(ModelCmd::Info { config }) => {
            let cfg = config.preset();
            let mut m = Rpin::new(&cfg, 0, &Device::flex())?;
            let (p, b) = rpin::model::weights::param_count(&mut m);
            println!("config {}", cfg.name);
            println!("parameters {p}");
            println!("batchnorm_buffer_elements {b}");
        }
        Cmd::Eval(a) => {
            let (model, device) = a.model.load()?;
            let table = if model.cfg.is_phyre() {
                let setup = a.setup.name();
                rpin::eval::phyre::table(&model, setup, a.tasks, &a.cache, a.batch, &device)?
            } else {
                let (videos, per_video, horizon) = (a.videos, a.per_video, a.horizon);
                rpin::eval::simb::tables(&model, videos, per_video, a.batch, horizon, &device)?
            };
            print!("{table}");
        }
        Cmd::Model(ModelCmd::Curve { manifest, out }) => {
            rpin::train::plot::plot_learning_curve(&manifest, &out)?;
            println!("wrote {}", out.display());
        }
        Cmd::Model(ModelCmd::Export {
            checkpoint,
            out,
            f16,
        }) => {
            let info = rpin::train::checkpoint::export_weights(&checkpoint, &out, f16)?;
            println!("{info}");
        }
        Cmd::Plan(a) => {
            let (model, device) = a.model.load()?;
            let table = if model.cfg.is_phyre() {
                let settings = rpin::plan::PhyrePlanSettings {
                    weights: a.model.weights.display().to_string(),
                    setup: a.setup.name().into(),
                    tasks: a.tasks,
                    candidates: a.candidates,
                    attempts: a.attempts,
                    seed: a.seed,
                };
                let results = a.results.as_deref();
                rpin::plan::phyre_table(&model, &settings, a.batch, results, a.resume, &device)?
            } else {
                rpin::plan::simb_table(&model, a.tasks, a.seed, &device)?
            };
            print!("{table}");
        }
        Cmd::Parity {
            dir,
            device,
            tolerance,
            grads,
            steps,
        } => {
            let device = rpin::device::open(device)?;
            let r = if grads {
                rpin::parity::run_grads(&dir, &device)?
            } else if steps {
                rpin::parity::run_steps(&dir, &device)?
            } else {
                rpin::parity::run_with_tolerance(&dir, &device, tolerance)?
            };
            for l in &r.lines {
                println!("{l}");
            }
            match (grads || steps, r.failed) {
                (false, _) => println!("max_abs_diff {:.3e}", r.max_diff),
                (true, false) if r.flipped.is_empty() => println!("within tolerance"),
                (true, false) => println!(
                    "within tolerance, with {} ReLU unit(s) within rounding of the kink on the other side",
                    r.flipped.len()
                ),
                (true, true) => println!("OUT OF TOLERANCE"),
            }
            if r.failed {
                return Ok(ExitCode::from(1));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// Names the sandbox settings a run changed, so its figures say what they measured.
fn print_sim_settings(sim: &[(String, String)]) {
    if !sim.is_empty() {
        let s: Vec<String> = sim.iter().map(|(k, v)| format!("{k}={v}")).collect();
        println!("sim settings: {}", s.join(" "));
    }
}

fn load_weights(path: &Path, cfg: &RpinConfig, device: &Device) -> Result<Rpin, String> {
    rpin::model::weights::load_file_for(path, cfg, device).map_err(|e| {
        let mut message = io_err(path, e);
        if rpin::train::checkpoint::is_checkpoint(path) {
            message += ". It is a training checkpoint: `rpin model export --checkpoint FILE --out WEIGHTS` writes its weights";
        }
        message
    })
}

fn main() -> ExitCode {
    // Rust ignores SIGPIPE, so printing into a closed pipe (`rpin model info | head -1`) would
    // panic; the default action ends the process quietly, as other command-line tools do.
    #[cfg(unix)]
    // SAFETY: called first in main, before any thread exists; SIG_DFL is a valid handler.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if !e.use_stderr() => e.exit(),
        Err(e) => {
            let msg = e.to_string();
            let text: Vec<&str> = msg
                .lines()
                .map(str::trim)
                .take_while(|l| !l.is_empty() && !l.starts_with("Usage:"))
                .collect();
            eprintln!("rpin: {}", text.join(" "));
            return ExitCode::from(2);
        }
    };
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("rpin: error: {e}");
            ExitCode::from(2)
        }
    }
}
