//! The on-disk sample cache: each sample's action, verdict and body poses per second, in
//! blocks of one task, so that a cut-off generation resumes at its last intact task.

use std::io::{Read, Write};
use std::path::Path;

use super::{split_tasks, task_samples, GenSettings, PhyreSample, PhyreSet};
use crate::sim::phyre::Action;
use crate::sim::SimError;

const MAGIC: &[u8; 8] = b"RPINPHY1";
const END: u32 = u32::MAX;

fn encode_block(task: usize, samples: &[PhyreSample]) -> Vec<u8> {
    let mut p = Vec::new();
    for x in samples {
        for v in [x.action.x, x.action.y, x.action.r] {
            p.extend(v.to_le_bytes());
        }
        p.push(x.solved as u8);
        p.extend((x.frames.len() as u16).to_le_bytes());
        p.extend((x.frames[0].len() as u16).to_le_bytes());
        for f in &x.frames {
            for b in f {
                for v in b {
                    p.extend(v.to_le_bytes());
                }
            }
        }
    }
    let mut out = Vec::with_capacity(p.len() + 20);
    out.extend((task as u32).to_le_bytes());
    out.extend((samples.len() as u32).to_le_bytes());
    out.extend((p.len() as u32).to_le_bytes());
    out.extend(crate::hash::fnv1a64(&p).to_le_bytes());
    out.extend(p);
    out
}

fn decode_payload(task: usize, n: usize, p: &[u8]) -> Option<Vec<PhyreSample>> {
    let mut r = crate::bytes::Reader::new(p);
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let action = Action::new(r.f32()?, r.f32()?, r.f32()?);
        let solved = r.take(1)?[0] != 0;
        let (nf, nb) = (r.u16()? as usize, r.u16()? as usize);
        let mut frames = Vec::with_capacity(nf);
        for _ in 0..nf {
            let mut f = Vec::with_capacity(nb);
            for _ in 0..nb {
                f.push([r.f32()?, r.f32()?, r.f32()?]);
            }
            frames.push(f);
        }
        out.push(PhyreSample {
            task,
            action,
            solved,
            frames,
        });
    }
    (r.pos() == p.len()).then_some(out)
}

/// What a cache file holds: its settings, the complete task blocks, where the valid part ends,
/// and whether generation finished.
struct Parsed {
    settings: Option<GenSettings>,
    samples: Vec<PhyreSample>,
    done_tasks: usize,
    valid_len: usize,
    complete: bool,
}

fn parse(bytes: &[u8]) -> Parsed {
    let mut p = Parsed {
        settings: None,
        samples: Vec::new(),
        done_tasks: 0,
        valid_len: 0,
        complete: false,
    };
    let mut r = crate::bytes::Reader::new(bytes);
    if r.take(8) != Some(&MAGIC[..]) {
        return p;
    }
    let Some(n) = r.u32() else { return p };
    let Some(json) = r.take(n as usize) else {
        return p;
    };
    let Ok(s) = serde_json::from_slice::<GenSettings>(json) else {
        return p;
    };
    p.settings = Some(s);
    p.valid_len = r.pos();
    while let Some(task) = r.u32() {
        if task == END {
            p.complete = r.pos() == bytes.len();
            if p.complete {
                p.valid_len = r.pos();
            }
            break;
        }
        let (Some(n), Some(len), Some(sum)) = (r.u32(), r.u32(), r.u64()) else {
            break;
        };
        let Some(payload) = r.take(len as usize) else {
            break;
        };
        if crate::hash::fnv1a64(payload) != sum {
            break;
        }
        let Some(samples) = decode_payload(task as usize, n as usize, payload) else {
            break;
        };
        p.samples.extend(samples);
        p.done_tasks += 1;
        p.valid_len = r.pos();
    }
    p
}

impl PhyreSet {
    /// Loads the cache at `path`, generating what is missing. A cache written with other
    /// settings is regenerated; a truncated or corrupt one is cut back to its last intact task
    /// and generation resumes from there. `progress(done, total)` is called after each task.
    pub fn load_or_generate(
        path: &Path,
        s: &GenSettings,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<Self, SimError> {
        let io = |e: std::io::Error| SimError::BadArgument(format!("{}: {e}", path.display()));
        let tasks = split_tasks(&s.setup, &s.split)?;
        let tasks: Vec<usize> = if s.max_tasks > 0 {
            tasks.into_iter().take(s.max_tasks).collect()
        } else {
            tasks
        };
        let mut bytes = Vec::new();
        if path.exists() {
            std::fs::File::open(path)
                .and_then(|mut f| f.read_to_end(&mut bytes))
                .map_err(io)?;
        }
        let mut parsed = parse(&bytes);
        if parsed.settings.as_ref() != Some(s) {
            let json = serde_json::to_vec(s).map_err(|e| SimError::BadArgument(e.to_string()))?;
            bytes = MAGIC.to_vec();
            bytes.extend((json.len() as u32).to_le_bytes());
            bytes.extend(json);
            std::fs::write(path, &bytes).map_err(io)?;
            parsed = parse(&bytes);
        } else if !parsed.complete && parsed.valid_len < bytes.len() {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io)?;
            f.set_len(parsed.valid_len as u64).map_err(io)?;
        }
        if !parsed.complete {
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(io)?;
            let start = parsed.done_tasks.min(tasks.len());
            // A few tasks at a time across the cores; blocks are written in task order.
            for chunk in tasks[start..].chunks(8) {
                let blocks: Vec<Result<Vec<PhyreSample>, SimError>> = {
                    use rayon::prelude::*;
                    chunk.par_iter().map(|&t| task_samples(s, t)).collect()
                };
                for (&t, b) in chunk.iter().zip(blocks) {
                    let b = b?;
                    f.write_all(&encode_block(t, &b)).map_err(io)?;
                    parsed.samples.extend(b);
                    parsed.done_tasks += 1;
                }
                f.flush().map_err(io)?;
                progress(parsed.done_tasks, tasks.len());
            }
            f.write_all(&END.to_le_bytes()).map_err(io)?;
            f.sync_all().map_err(io)?;
        }
        Ok(PhyreSet {
            settings: s.clone(),
            samples: parsed.samples,
        })
    }
}
