//! A structure-aware mutation fuzzer of every reader of the project's file formats.
//!
//! Each target starts from a valid input made here (a PLY of random Gaussians, a g2o graph, a
//! TUM and a Replica trajectory, the files of a tiny synthetic sequence with its radio channel,
//! a measurement file, an EXR, a .glb, a SLAM configuration and checkpoint) and feeds its
//! reader mutants of it: bit flips, random bytes, inserted, deleted, duplicated and truncated
//! ranges, and for binary formats 32-bit words overwritten with boundary values (0, 2³¹, 2³² −
//! 1, NaN, ∞: the counts and sizes of headers); for text formats also numbers replaced by
//! boundary values (NaN, ±∞, 1e308, 2⁶⁴, −1, denormals), lines deleted, duplicated and swapped.
//!
//! Every input must give `Ok` or an error. A panic, an input that takes longer than
//! `max_input_ms`, or one after which the process's peak resident memory exceeds
//! `max_rss_mib` is a failure; its input is saved under the output folder. Before each input
//! runs it is written to `current.bin` there, so that an abort (which no handler can catch)
//! leaves its reproducer behind.

mod targets;

pub use targets::targets;

use radio::rng::Rng;
use std::panic::AssertUnwindSafe;
use std::path::PathBuf;
use std::time::Instant;

/// A reader: the input's bytes to Ok or an error message.
type Parse = Box<dyn Fn(&[u8]) -> Result<(), String>>;

/// A reader under test.
pub struct Target {
    /// Name (the format).
    pub name: &'static str,
    /// The valid input the mutants start from.
    pub seed: Vec<u8>,
    /// Text format (numbers and lines are mutated as such).
    pub text: bool,
    parse: Parse,
}

impl std::fmt::Debug for Target {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Target")
            .field("name", &self.name)
            .field("seed_bytes", &self.seed.len())
            .field("text", &self.text)
            .finish()
    }
}

/// Options of [`run`].
#[derive(Debug, Clone)]
pub struct FuzzOptions {
    /// Total time, seconds, shared evenly between the targets.
    pub seconds: f64,
    /// Seed of the mutations.
    pub seed: u64,
    /// Longest time one input may take, milliseconds.
    pub max_input_ms: f64,
    /// Largest peak resident memory of the process, MiB.
    pub max_rss_mib: u64,
    /// Only the targets whose name contains this.
    pub only: Option<String>,
    /// Where failing inputs (and `current.bin`) go.
    pub out: PathBuf,
}

/// One failing input.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Failure {
    /// `panic`, `slow` or `memory`.
    pub kind: &'static str,
    /// What happened.
    pub message: String,
    /// The input, saved.
    pub input: PathBuf,
}

/// What one target went through.
#[derive(Debug, Clone, serde::Serialize)]
pub struct TargetReport {
    /// Target name.
    pub target: String,
    /// Inputs run.
    pub inputs: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Inputs it refused with an error.
    pub refused: u64,
    /// Slowest input, milliseconds.
    pub slowest_ms: f64,
    /// Failures (at most 10 kept).
    pub failures: Vec<Failure>,
    /// A few of the errors seen, for the reader to judge.
    pub sample_errors: Vec<String>,
}

fn rss_peak_mib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024)
}

fn below(rng: &mut Rng, n: usize) -> usize {
    if n == 0 {
        0
    } else {
        (rng.next_u64() % n as u64) as usize
    }
}

const TEXT_VALUES: [&str; 16] = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "NaN",
    "nan",
    "inf",
    "-inf",
    "4294967296",
    "18446744073709551616",
    "99999999999999999999999",
    "1e-320",
    "2147483648",
    "-0",
    "3",
    "\"\"",
];

const WORDS: [u32; 10] = [
    0,
    1,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
    0x7FC0_0000,
    0x7F80_0000,
    0xFF80_0000,
    0x0010_0000,
    0x4000_0000,
];

/// Spans of number tokens in `t` (digits, signs, dots, exponents).
fn numbers(t: &[u8]) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < t.len() {
        if t[i].is_ascii_digit() {
            let mut a = i;
            if a > 0 && t[a - 1] == b'-' {
                a -= 1;
            }
            let mut b = i;
            while b < t.len() && (t[b].is_ascii_digit() || matches!(t[b], b'.' | b'e' | b'E')) {
                b += 1;
            }
            out.push((a, b));
            i = b;
        } else {
            i += 1;
        }
    }
    out
}

/// One mutant of `seed`: one to four mutations (see the module notes).
pub fn mutate(seed: &[u8], text: bool, rng: &mut Rng) -> Vec<u8> {
    let mut v = seed.to_vec();
    let n = 1 + below(rng, 4);
    for _ in 0..n {
        let ops = if text { 11 } else { 8 };
        let len = v.len();
        match below(rng, ops) {
            0 if len > 0 => {
                let i = below(rng, len);
                v[i] ^= 1 << below(rng, 8);
            }
            1 if len > 0 => {
                let i = below(rng, len);
                v[i] = rng.next_u64() as u8;
            }
            2 => {
                let i = below(rng, len + 1);
                let k = 1 + below(rng, 16);
                let bytes: Vec<u8> = (0..k).map(|_| rng.next_u64() as u8).collect();
                v.splice(i..i, bytes);
            }
            3 if len > 0 => {
                let i = below(rng, len);
                let k = 1 + below(rng, (len - i).min(64));
                v.drain(i..i + k);
            }
            4 if len > 0 => {
                let i = below(rng, len);
                let k = 1 + below(rng, (len - i).min(256));
                let chunk = v[i..i + k].to_vec();
                let j = below(rng, len + 1);
                v.splice(j..j, chunk);
            }
            5 if len > 0 => v.truncate(below(rng, len)),
            6 | 7 if !text && len >= 4 => {
                let i = below(rng, len / 4) * 4;
                let w = WORDS[below(rng, WORDS.len())];
                v[i..i + 4].copy_from_slice(&w.to_le_bytes());
            }
            6..=8 if text => {
                let spans = numbers(&v);
                if !spans.is_empty() {
                    let (a, b) = spans[below(rng, spans.len())];
                    let r = TEXT_VALUES[below(rng, TEXT_VALUES.len())];
                    v.splice(a..b, r.bytes());
                }
            }
            9 | 10 if text => {
                let lines: Vec<&[u8]> = v.split(|b| *b == b'\n').collect();
                if lines.len() > 1 {
                    let mut l: Vec<Vec<u8>> = lines.iter().map(|s| s.to_vec()).collect();
                    let i = below(rng, l.len());
                    match below(rng, 3) {
                        0 => {
                            l.remove(i);
                        }
                        1 => {
                            let d = l[i].clone();
                            l.insert(i, d);
                        }
                        _ => {
                            let j = below(rng, l.len());
                            l.swap(i, j);
                        }
                    }
                    v = l.join(&b'\n');
                }
            }
            _ => {}
        }
    }
    v
}

/// Runs every target (or `opts.only`) for its share of `opts.seconds`; `progress` gets each
/// target's report as it finishes.
pub fn run(
    targets: &[Target],
    opts: &FuzzOptions,
    mut progress: impl FnMut(&TargetReport),
) -> anyhow::Result<Vec<TargetReport>> {
    std::fs::create_dir_all(&opts.out)?;
    let chosen: Vec<&Target> = targets
        .iter()
        .filter(|t| {
            opts.only
                .as_ref()
                .is_none_or(|o| t.name.contains(o.as_str()))
        })
        .collect();
    if chosen.is_empty() {
        anyhow::bail!("no fuzz target matches {:?}", opts.only);
    }
    let share = opts.seconds / chosen.len() as f64;
    // Panics are the findings: keep their messages, not the default hook's stderr lines.
    // Only this thread's: other threads' panics (other tests of the same binary) still reach
    // the hook that was in place, which is put back at the end.
    let last_panic = std::sync::Arc::new(std::sync::Mutex::new(String::new()));
    let hook_msg = last_panic.clone();
    let previous = std::sync::Arc::new(std::panic::take_hook());
    let fuzz_thread = std::thread::current().id();
    let chained = previous.clone();
    std::panic::set_hook(Box::new(move |info| {
        if std::thread::current().id() == fuzz_thread {
            if let Ok(mut m) = hook_msg.lock() {
                *m = info.to_string();
            }
        } else {
            chained(info);
        }
    }));
    let current = opts.out.join("current.bin");
    let mut reports = Vec::new();
    for (ti, t) in chosen.iter().enumerate() {
        let mut rng = Rng::new(opts.seed, 0xF0_0000 + ti as u64);
        let mut rep = TargetReport {
            target: t.name.into(),
            inputs: 0,
            accepted: 0,
            refused: 0,
            slowest_ms: 0.0,
            failures: Vec::new(),
            sample_errors: Vec::new(),
        };
        let t0 = Instant::now();
        // The seed itself first: a reader must accept its own format.
        let mut input = t.seed.clone();
        while rep.inputs == 0 || t0.elapsed().as_secs_f64() < share {
            if rep.inputs > 0 {
                input = mutate(&t.seed, t.text, &mut rng);
            }
            std::fs::write(&current, &input)?;
            let ti0 = Instant::now();
            let r = std::panic::catch_unwind(AssertUnwindSafe(|| (t.parse)(&input)));
            let ms = ti0.elapsed().as_secs_f64() * 1e3;
            rep.inputs += 1;
            rep.slowest_ms = rep.slowest_ms.max(ms);
            let mut fail = |kind: &'static str, message: String| {
                if rep.failures.len() < 10 {
                    let p = opts.out.join(format!(
                        "{}-{kind}-{}.bin",
                        t.name.replace([' ', '.'], "_"),
                        rep.inputs
                    ));
                    let _ = std::fs::write(&p, &input);
                    rep.failures.push(Failure {
                        kind,
                        message,
                        input: p,
                    });
                }
            };
            match r {
                Ok(Ok(())) => rep.accepted += 1,
                Ok(Err(e)) => {
                    rep.refused += 1;
                    if rep.inputs == 1 {
                        fail("panic", format!("the valid seed was refused: {e}"));
                    } else if rep.sample_errors.len() < 3 && !rep.sample_errors.contains(&e) {
                        rep.sample_errors.push(e);
                    }
                }
                Err(_) => {
                    let m = last_panic.lock().map(|m| m.clone()).unwrap_or_default();
                    fail("panic", m);
                }
            }
            if ms > opts.max_input_ms {
                fail("slow", format!("{ms:.0} ms"));
            }
            if let Some(mib) = rss_peak_mib()
                && mib > opts.max_rss_mib
            {
                fail("memory", format!("peak resident memory {mib} MiB"));
                break;
            }
        }
        progress(&rep);
        reports.push(rep);
    }
    let _ = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| previous(info)));
    let _ = std::fs::remove_file(&current);
    Ok(reports)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mutants_differ_and_numbers_are_found() {
        let seed = b"VERTEX_SE2 0 1.5 -2e3 0\nEDGE_SE2 0 1 0.5 0 0\n".to_vec();
        let spans = numbers(&seed);
        let toks: Vec<&str> = spans
            .iter()
            .map(|(a, b)| std::str::from_utf8(&seed[*a..*b]).unwrap_or(""))
            .collect();
        assert_eq!(toks[..4], ["2", "0", "1.5", "-2e3"]);
        let mut rng = Rng::new(1, 2);
        let changed = (0..200)
            .filter(|_| mutate(&seed, true, &mut rng) != seed)
            .count();
        assert!(changed > 150, "{changed} of 200 mutants differ");
    }

    #[test]
    fn a_reader_that_panics_or_trusts_a_count_is_caught() {
        // A reader that indexes by a count taken from its input, as the PLY reader once
        // reserved by its header: the fuzzer must report the panic and keep the input.
        let t = Target {
            name: "trusting",
            seed: b"count 3\n1 2 3\n".to_vec(),
            text: true,
            parse: Box::new(|b| {
                let t = String::from_utf8_lossy(b);
                let mut lines = t.lines();
                let n: usize = lines
                    .next()
                    .and_then(|l| l.strip_prefix("count "))
                    .and_then(|v| v.parse().ok())
                    .ok_or("no count")?;
                let vals: Vec<&str> = lines.next().ok_or("no values")?.split(' ').collect();
                let _ = vals[n - 1];
                Ok(())
            }),
        };
        let dir = std::env::temp_dir().join(format!("mipslam-fuzz-test-{}", std::process::id()));
        let opts = FuzzOptions {
            seconds: 0.5,
            seed: 1,
            max_input_ms: 2000.0,
            max_rss_mib: 4096,
            only: None,
            out: dir.clone(),
        };
        let r = run(&[t], &opts, |_| {}).expect("runs");
        let _ = std::fs::remove_dir_all(&dir);
        assert!(r[0].accepted > 0);
        assert!(
            r[0].failures
                .iter()
                .any(|f| f.kind == "panic" && f.message.contains("index")),
            "{:?}",
            r[0].failures
        );
    }
}
