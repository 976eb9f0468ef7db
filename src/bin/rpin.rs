use std::path::PathBuf;
use std::process::ExitCode;

use burn::tensor::Device;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "rpin",
    about = "RPIN tools: sandbox, model, parity, evaluation"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Check the port against an official parity fixture.
    Parity { dir: PathBuf },
    /// Model facts.
    Model {
        #[command(subcommand)]
        what: ModelCmd,
    },
}

#[derive(Subcommand)]
enum ModelCmd {
    /// Parameter counts of a configuration.
    Info {
        #[arg(long, default_value = "simb")]
        config: String,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let device = Device::flex();
    match cli.cmd {
        Cmd::Parity { dir } => match rpin::parity::run(&dir, &device) {
            Ok(r) => {
                for l in &r.lines {
                    println!("{l}");
                }
                println!("max_abs_diff {:.3e}", r.max_diff);
                if r.failed {
                    ExitCode::from(1)
                } else {
                    ExitCode::SUCCESS
                }
            }
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::from(2)
            }
        },
        Cmd::Model {
            what: ModelCmd::Info { config },
        } => {
            let cfg = match rpin::model::RpinConfig::preset(&config) {
                Ok(c) => c,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let mut m = match rpin::model::Rpin::new(&cfg, 0, &device) {
                Ok(m) => m,
                Err(e) => {
                    eprintln!("error: {e}");
                    return ExitCode::from(2);
                }
            };
            let (p, b) = rpin::model::weights::param_count(&mut m);
            println!("config {}", cfg.name);
            println!("parameters {p}");
            println!("batchnorm_buffer_elements {b}");
            ExitCode::SUCCESS
        }
    }
}
