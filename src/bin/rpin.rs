//! `rpin`: the sandbox, the model and the evaluation from the command line. Each subcommand is
//! a thin wrapper over a library function; any error prints one line and exits 2.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use burn::tensor::Device;
use clap::builder::PossibleValuesParser;
use clap::{Args, Parser, Subcommand};
use rpin::cli::{positive_f32, u64_in, usize_in, CONFIGS, SETUPS};
use rpin::device::DeviceSpec;
use rpin::io::{err as io_err, write_png};
use rpin::model::{Rpin, RpinConfig};
use rpin::render::render_simb_video_frame;
use rpin::sim::simb::{bench_videos_per_sec, write_dataset_json, SimbConfig};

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
        #[arg(long, value_parser = ["even", "odd"])]
        templates: Option<String>,
        /// Print every disagreeing (task, action).
        #[arg(long)]
        verbose: bool,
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
    Plan {
        /// simb or phyre (any PHYRE weights with a success classifier; an official state dict
        /// without rpin's config is read as this configuration).
        #[arg(long, default_value = "simb", value_parser = PossibleValuesParser::new(CONFIGS))]
        config: String,
        /// rpin or official weights (.safetensors or .pth).
        #[arg(long)]
        weights: PathBuf,
        /// SimB tasks per table row; PHYRE fold-0 test tasks (spread evenly over the 500), 1 to
        /// 1000.
        #[arg(long, default_value_t = 20, value_parser = usize_in::<1, 1000>)]
        tasks: usize,
        #[arg(long, default_value_t = 4000)]
        seed: u64,
        /// PHYRE: ball_within_template (PHYRE-W) or ball_cross_template (PHYRE-C).
        #[arg(long, default_value = "ball_within_template", value_parser = PossibleValuesParser::new(SETUPS))]
        setup: String,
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
        /// cpu (burn-flex, default), wgpu[:N] (the `wgpu` feature) or tch (the `tch` feature).
        #[arg(long, default_value = "cpu")]
        device: DeviceSpec,
        /// PHYRE: save each task's result to this JSON-lines file as it finishes.
        #[arg(long)]
        results: Option<PathBuf>,
        /// PHYRE: continue the run saved in --results, skipping the tasks it holds.
        #[arg(long, requires = "results")]
        resume: bool,
    },
    /// The paper's prediction tables for trained weights.
    Eval {
        /// simb (Table 1 on SimB, Table 3 on SimB-5) or phyre (Table 2 on PHYRE-W or -C).
        #[arg(long, default_value = "simb", value_parser = PossibleValuesParser::new(CONFIGS))]
        config: String,
        /// PHYRE: ball_within_template (PHYRE-W) or ball_cross_template (PHYRE-C).
        #[arg(long, default_value = "ball_within_template", value_parser = PossibleValuesParser::new(SETUPS))]
        setup: String,
        /// PHYRE: fold-0 test tasks simulated (0: all 500).
        #[arg(long, default_value_t = 100, value_parser = usize_in::<0, 500>)]
        tasks: usize,
        /// PHYRE: where the simulated test samples are cached.
        #[arg(long, default_value = "runs/data")]
        cache: PathBuf,
        /// rpin or official weights (.safetensors or .pth).
        #[arg(long)]
        weights: PathBuf,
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
        /// cpu (burn-flex, default), wgpu[:N] (the `wgpu` feature) or tch (the `tch` feature).
        #[arg(long, default_value = "cpu")]
        device: DeviceSpec,
    },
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
        #[arg(long, allow_hyphen_values = true)]
        action: Option<String>,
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
        #[arg(long, default_value = "simb", value_parser = PossibleValuesParser::new(CONFIGS))]
        config: String,
        /// 1 to 1024.
        #[arg(long, default_value_t = 32, value_parser = usize_in::<1, 1024>)]
        batch: usize,
        /// 1 to 10000.
        #[arg(long, default_value_t = 5, value_parser = u64_in::<1, 10000>)]
        steps: u64,
        /// cpu (burn-flex, default), wgpu[:N] (the `wgpu` feature) or tch (the `tch` feature).
        #[arg(long, default_value = "cpu")]
        device: DeviceSpec,
    },
}

#[derive(Subcommand)]
enum ModelCmd {
    /// Parameter counts of a configuration.
    Info {
        /// simb, phyre, phyre-plan, simb-small or phyre-small.
        #[arg(long, default_value = "simb", value_parser = PossibleValuesParser::new(CONFIGS))]
        config: String,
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

fn preset(name: &str) -> Result<RpinConfig, String> {
    RpinConfig::preset(name)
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
                write_dataset_json(w, &cfg, videos, seed).map_err(|e| e.to_string())
            })?;
        }
        Cmd::Render(RenderCmd::Simb {
            seed,
            frame,
            out,
            scale,
            table,
        }) => {
            let img = render_simb_video_frame(&table.config(), seed, frame, scale)
                .map_err(|e| e.to_string())?;
            write_png(&out, &img.data, img.width, img.height)?;
        }
        Cmd::Render(RenderCmd::Phyre {
            task,
            action,
            frame,
            out,
        }) => {
            let rgb = rpin::render::phyre::cli_frame(&task, action.as_deref(), frame)
                .map_err(|e| e.to_string())?;
            let side = rpin::sim::phyre::SCENE_SIZE as u32;
            write_png(&out, &rgb, side, side)?;
        }
        Cmd::PhyreAgree {
            labels,
            templates,
            verbose,
        } => {
            use rpin::sim::phyre;
            let bytes = rpin::io::read(&labels)?;
            let mut l = phyre::parse_labels(&String::from_utf8_lossy(&bytes))
                .map_err(|e| io_err(&labels, e))?;
            if let Some(sel) = &templates {
                let even = sel == "even";
                l.tasks.retain(|id, _| {
                    id.get(..5)
                        .and_then(|t| t.parse::<u32>().ok())
                        .is_some_and(|t| t.is_multiple_of(2) == even)
                });
            }
            if l.tasks.values().all(|v| v.is_empty()) {
                return Err(format!(
                    "{}: no labelled actions{}: nothing to compare",
                    labels.display(),
                    templates.map_or(String::new(), |t| format!(" in {t} templates"))
                ));
            }
            let tasks = phyre::load_tasks().map_err(|e| e.to_string())?;
            let res = phyre::agree_all(tasks, &l, &phyre::SimParams::default())
                .map_err(|e| e.to_string())?;
            if verbose {
                for r in &res {
                    if !r.disagreements.is_empty() {
                        println!("{} disagree {:?}", r.task_id, r.disagreements);
                    }
                }
            }
            println!("{}", phyre::report(&res));
        }
        Cmd::Bench(BenchCmd::Sim { secs }) => {
            println!("simb_videos_per_s {:.1}", bench_videos_per_sec(secs));
            let r =
                rpin::sim::phyre::bench::bench_sim(1000, &rpin::sim::phyre::SimParams::default())
                    .map_err(|e| e.to_string())?;
            println!("{r}");
        }
        Cmd::Bench(BenchCmd::Model { reps, device }) => {
            let device = rpin::device::open(device)?;
            for (name, steps) in [("simb", 20), ("phyre", 10)] {
                let t = rpin::bench::model_times(&preset(name)?, steps, reps, &device)?;
                println!(
                    "{name}: backbone_ms {:.2} rollout_step_ms {:.2} rollout_ms {:.2} (T={steps}, batch 1)",
                    t.backbone_ms, t.step_ms, t.rollout_ms
                );
            }
        }
        Cmd::Bench(BenchCmd::Train {
            config,
            batch,
            steps,
            device,
        }) => {
            let device = rpin::device::open(device)?;
            let t = rpin::bench::train_times(&preset(&config)?, batch, steps, &device)?;
            println!(
                "per step (median): data {:.1} ms, forward+loss {:.1} ms, backward {:.1} ms, adam {:.1} ms",
                t.data_ms, t.forward_ms, t.backward_ms, t.optim_ms
            );
            println!(
                "train {config} batch {batch}: samples_per_s {:.2}",
                t.samples_per_s
            );
        }
        Cmd::Model(ModelCmd::Info { config }) => {
            let cfg = preset(&config)?;
            let mut m = Rpin::new(&cfg, 0, &Device::flex())?;
            let (p, b) = rpin::model::weights::param_count(&mut m);
            println!("config {}", cfg.name);
            println!("parameters {p}");
            println!("batchnorm_buffer_elements {b}");
        }
        Cmd::Eval {
            config,
            setup,
            tasks,
            cache,
            weights,
            videos,
            per_video,
            batch,
            horizon,
            device,
        } => {
            let device = rpin::device::open(device)?;
            if config.starts_with("phyre") {
                print!(
                    "{}",
                    eval_phyre(&config, &weights, &setup, tasks, &cache, batch, &device)?
                );
                return Ok(ExitCode::SUCCESS);
            }
            print!(
                "{}",
                eval_simb(&config, &weights, videos, per_video, batch, horizon, &device)?
            );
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
        Cmd::Plan {
            config,
            weights,
            tasks,
            seed,
            setup,
            candidates,
            attempts,
            batch,
            device,
            results,
            resume,
        } => {
            let device = rpin::device::open(device)?;
            if config.starts_with("phyre") {
                let run = PlanRun {
                    config,
                    weights,
                    setup,
                    tasks,
                    candidates,
                    attempts,
                    batch,
                    seed,
                    results,
                    resume,
                };
                print!("{}", plan_phyre(&run, &device)?);
                return Ok(ExitCode::SUCCESS);
            }
            let model = load_weights(&weights, &preset(&config)?, &device)?;
            print!(
                "{}",
                rpin::plan::plan_simb(&model, tasks, seed, &device)?.table()
            );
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
                (true, false) => println!("within tolerance"),
                (true, true) => println!("OUT OF TOLERANCE"),
            }
            if r.failed {
                return Ok(ExitCode::from(1));
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn load_weights(path: &Path, expect: &RpinConfig, device: &Device) -> Result<Rpin, String> {
    rpin::model::weights::load_file(path, Some(expect), device).map_err(|e| io_err(path, e))
}

/// PHYRE weights of any size: an rpin file's own config decides, and it must be a PHYRE model;
/// an official state dict is read as `config`.
fn load_phyre_weights(path: &Path, config: &str, device: &Device) -> Result<Rpin, String> {
    let (tensors, meta) = rpin::model::weights::read_file(path).map_err(|e| io_err(path, e))?;
    let fallback = preset(config)?;
    let expect = (!meta.contains_key(rpin::model::weights::FORMAT_KEY)).then_some(&fallback);
    let model = rpin::model::weights::from_tensors(tensors, &meta, expect, device)
        .map_err(|e| io_err(path, e))?;
    if !model.cfg.is_phyre() {
        return Err(format!(
            "{}: holds a '{}' model, not a PHYRE one",
            path.display(),
            model.cfg.name
        ));
    }
    Ok(model)
}

fn eval_phyre(
    config: &str,
    weights: &Path,
    setup: &str,
    tasks: usize,
    cache: &Path,
    batch: usize,
    device: &Device,
) -> Result<String, String> {
    use rpin::data::phyre::{GenSettings, PhyreSet};
    let model = load_phyre_weights(weights, config, device)?;
    // The paper's protocol: T = 5 seconds in training, errors on [0, T] and [T, 2T].
    let t = 5;
    let mut g = GenSettings::new(setup, "test", 2 * t + 1);
    g.max_tasks = tasks;
    std::fs::create_dir_all(cache).map_err(|e| io_err(cache, e))?;
    let path = cache.join(g.file_name());
    let set = PhyreSet::load_or_generate(&path, &g, |d, n| {
        eprint!("\rsimulating test tasks: {d}/{n}")
    })
    .map_err(|e| e.to_string())?;
    eprintln!();
    let total = set.samples.len();
    if total == 0 {
        return Err(format!("{}: no test samples to evaluate", path.display()));
    }
    let rows = rpin::eval::phyre::rows(&model, &set, 2 * t, batch, device, |d| {
        eprint!("\rpredicting: {d}/{total} samples")
    })?;
    eprintln!();
    let name = if setup.contains("cross") {
        "PHYRE-C"
    } else {
        "PHYRE-W"
    };
    let caption = format!(
        "{name} fold 0: error x1000 of normalised box centres, {total} simulations ({:.0}% solved) \
         of the first {} test tasks, k=1, T={t} s, model '{}'",
        100.0 * set.solved_fraction(),
        if tasks == 0 { 500 } else { tasks },
        model.cfg.name
    );
    Ok(rpin::eval::simb::table(&rows, t, &caption))
}

struct PlanRun {
    config: String,
    weights: PathBuf,
    setup: String,
    tasks: usize,
    candidates: usize,
    attempts: usize,
    batch: usize,
    seed: u64,
    results: Option<PathBuf>,
    resume: bool,
}

fn plan_phyre(run: &PlanRun, device: &Device) -> Result<String, String> {
    use rpin::plan::{phyre_plan_rows, PhyrePlanLog, PhyrePlanSettings};
    let test = rpin::sim::phyre::fold0(&run.setup)
        .map_err(|e| e.to_string())?
        .test;
    let n = run.tasks.min(test.len());
    let ids: Vec<String> = (0..n).map(|i| test[i * test.len() / n].clone()).collect();
    let settings = PhyrePlanSettings {
        weights: run.weights.display().to_string(),
        setup: run.setup.clone(),
        tasks: n,
        candidates: run.candidates,
        attempts: run.attempts,
        seed: run.seed,
    };
    let model = load_phyre_weights(&run.weights, &run.config, device)?;
    let (mut log, done) = match &run.results {
        Some(path) => {
            let (log, done) = PhyrePlanLog::open(path, &settings, run.resume)?;
            (Some(log), done)
        }
        None => (None, Vec::new()),
    };
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "PHYRE planning {bar:30} {pos}/{len} tasks, {elapsed} spent, {eta} left",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let already = ids
        .iter()
        .filter(|id| done.iter().any(|r| &r.task == *id))
        .count();
    bar.set_position(already as u64);
    let results = rpin::plan::plan_phyre(
        &model,
        &ids,
        run.candidates,
        run.attempts,
        run.batch,
        run.seed,
        device,
        &done,
        |r| {
            bar.inc(1);
            match log.as_mut() {
                Some(log) => log.append(r),
                None => Ok(()),
            }
        },
    )?;
    bar.finish_and_clear();
    let rows = phyre_plan_rows(&results, run.attempts);
    let name = if run.setup.contains("cross") {
        "PHYRE-C"
    } else {
        "PHYRE-W"
    };
    let mut out = format!(
        "{name} fold 0: AUCCESS x100 over {} attempts, {n} test tasks spread over the \
         split's {}, {} candidate actions per task (the first valid ones of PHYRE's \
         10k), model '{}'\n\n| method | AUCCESS | solved within {} (%) |\n| --- | ---: | ---: |\n",
        run.attempts,
        test.len(),
        run.candidates,
        model.cfg.name,
        run.attempts,
    );
    for r in rows {
        out += &format!("| {} | {:.2} | {:.1} |\n", r.name, r.auccess, r.solved);
    }
    Ok(out)
}

fn eval_simb(
    config: &str,
    weights: &Path,
    videos: usize,
    per_video: usize,
    batch: usize,
    t: usize,
    device: &Device,
) -> Result<String, String> {
    use rpin::data::simb::{SimbSet, TEST5_SEED, TEST_SEED};
    use rpin::eval::simb::{baselines, model_row, table, table_avg, test_windows};
    let model = load_weights(weights, &preset(config)?, device)?;
    let k = model.cfg.input_size;
    let mut out = String::new();
    for (balls, seed) in [(3usize, TEST_SEED), (5, TEST5_SEED)] {
        let set = SimbSet::generate(&SimbConfig::with_balls(balls), videos, seed)
            .map_err(|e| e.to_string())?;
        let windows = test_windows(&set, k, 2 * t, per_video);
        if windows.is_empty() {
            return Err(format!(
                "no SimB-{balls} test window of {k} input and {} predicted frames fits a {}-frame video (lower --horizon)",
                2 * t,
                set.cfg.frames
            ));
        }
        let mut rows = vec![model_row(
            &model,
            &set,
            &windows,
            2 * t,
            batch,
            device,
            |d| eprint!("\rSimB-{balls}: {d}/{} windows", windows.len()),
        )?];
        eprintln!();
        rows.extend(baselines(&set, &windows, k, 2 * t));
        let caption = format!(
            "SimB{}: error x1000 of normalised box centres, {} test windows ({videos} videos, seed {seed}), k={k}, T={t}",
            if balls == 3 { String::new() } else { format!("-{balls}") },
            windows.len()
        );
        out += &if balls == 3 {
            table(&rows, t, &caption)
        } else {
            table_avg(&rows, t, &caption)
        };
        out += "\n";
    }
    Ok(out)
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
