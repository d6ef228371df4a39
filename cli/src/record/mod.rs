//! `ecoself record`: recordings of what the daemon sees (`docs/recording.md`). Live, beside a
//! running daemon (`--config`, [`live`]); or the import of existing logs: a `candump -l` log
//! of the encoder bus and a CSV of the camera detections become one recording, the messages
//! in time order, so a run logged with standard tools can be replayed like one recorded by
//! ecoself.

mod candump;
mod detections_csv;
mod live;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufReader;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use recording::{Recorder, RecorderOptions};

use crate::files;
use crate::stdout::outln;
use candump::CandumpReader;
use detections_csv::{DetectionsReader, OFFSET_KEY};

#[derive(Args)]
#[command(group = clap::ArgGroup::new("source").required(true).args(["config", "from_candump"]))]
pub struct RecordArgs {
    /// Record live: the daemon's configuration file, whose `[can]` and `[ipc]` tables say
    /// what to record (until SIGINT/SIGTERM or --duration-s).
    #[arg(long, value_name = "ecoselfd.toml")]
    config: Option<PathBuf>,
    /// Live: start a new file when the current one reaches this size (MB); the files are
    /// `S.mcap`, `S.001.mcap`, `S.002.mcap`, …
    #[arg(long, default_value_t = 512, requires = "config")]
    split_mb: u64,
    /// Live: stop after this many seconds.
    #[arg(long, requires = "config")]
    duration_s: Option<f64>,
    /// Import: a `candump -l` log of the encoder bus (its stamps are CLOCK_REALTIME).
    #[arg(long, value_name = "FILE.log", requires = "detections")]
    from_candump: Option<PathBuf>,
    /// Import: the camera detections of the same run, a CSV with the columns of
    /// docs/recording.md (times CLOCK_MONOTONIC).
    #[arg(long, value_name = "FILE.csv", requires = "from_candump")]
    detections: Option<PathBuf>,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC of the logging machine during the run, ns, to put the
    /// log's stamps on the detections' clock. Default: the CSV's
    /// `# realtime_minus_monotonic_ns=N` comment.
    #[arg(long, value_name = "N", allow_hyphen_values = true)]
    realtime_minus_monotonic_ns: Option<i64>,
    /// The interface whose frames are imported (needed when the log holds several).
    #[arg(long, value_name = "IFACE")]
    interface: Option<String>,
    /// The recording to write (replaced atomically: a failed import leaves what was there).
    #[arg(long, value_name = "S.mcap")]
    out: PathBuf,
}

/// Input skipped, counted by reason; the first [`Skipped::SHOWN`] are reported on stderr
/// with FILE:LINE, so a log with the odd garbage line imports and says where it was.
#[derive(Debug)]
pub struct Skipped {
    path: PathBuf,
    by_reason: BTreeMap<&'static str, u64>,
}

impl Skipped {
    /// Skips reported one by one per input file; the rest are only counted.
    pub(crate) const SHOWN: u64 = 10;

    fn new(path: &Path) -> Self {
        Self { path: path.to_path_buf(), by_reason: BTreeMap::new() }
    }

    fn add(&mut self, line: u64, reason: &'static str, detail: &str) {
        *self.by_reason.entry(reason).or_default() += 1;
        let n = self.total();
        if n <= Self::SHOWN {
            eprintln!("ecoself: warning: {}:{line}: {detail} (skipped)", self.path.display());
        }
        if n == Self::SHOWN + 1 {
            eprintln!("ecoself: warning: {}: more skipped lines; counted, not shown", self.path.display());
        }
    }

    fn total(&self) -> u64 {
        self.by_reason.values().sum()
    }

    /// `reason: count, …`, or `none`.
    fn summary(&self) -> String {
        if self.by_reason.is_empty() {
            return "none".into();
        }
        self.by_reason.iter().map(|(r, n)| format!("{r}: {n}")).collect::<Vec<_>>().join(", ")
    }
}

/// First and last time of a stream, CLOCK_MONOTONIC ns.
#[derive(Clone, Copy, Default)]
struct Span(Option<(u64, u64)>);

impl Span {
    fn add(&mut self, t: u64) {
        self.0 = Some(self.0.map_or((t, t), |(a, _)| (a, t)));
    }

    fn describe(&self) -> String {
        self.0.map_or("nothing".into(), |(a, b)| format!("{:.6} … {:.6} s", a as f64 * 1e-9, b as f64 * 1e-9))
    }
}

fn open(path: &Path) -> Result<BufReader<File>> {
    Ok(BufReader::new(File::open(path).with_context(|| format!("cannot read {}", path.display()))?))
}

pub fn run(a: RecordArgs) -> Result<()> {
    match (&a.config, &a.from_candump, &a.detections) {
        (Some(config), _, _) => live::run(config, &a.out, a.split_mb, a.duration_s),
        (None, Some(log), Some(csv)) => import(&a, log, csv),
        _ => bail!("give --config (live) or --from-candump with --detections (import)"),
    }
}

/// The import of a candump log and a detections CSV.
fn import(a: &RecordArgs, log: &Path, csv: &Path) -> Result<()> {
    let mut detections = DetectionsReader::open(csv, open(csv)?)?;
    let Some(offset_ns) = a.realtime_minus_monotonic_ns.or(detections.offset_ns) else {
        bail!(
            "no clock offset: {} is stamped in CLOCK_REALTIME, {} in CLOCK_MONOTONIC; give \
             --realtime-minus-monotonic-ns N or the comment `# {OFFSET_KEY}=N` before the CSV's header",
            log.display(),
            csv.display()
        );
    };
    let mut can = CandumpReader::new(log, open(log)?, a.interface.clone(), offset_ns);
    let mut metadata = BTreeMap::new();
    metadata.insert("source".to_string(), "candump import".to_string());
    metadata.insert("candump".to_string(), log.display().to_string());
    metadata.insert("detections".to_string(), csv.display().to_string());
    metadata.insert(OFFSET_KEY.to_string(), offset_ns.to_string());
    let (can_span, det_span, counts) = files::replace_with(&a.out, |tmp| {
        let mut rec = Recorder::create(tmp, RecorderOptions { metadata, ..Default::default() })?;
        let (mut can_span, mut det_span) = (Span::default(), Span::default());
        let mut next_can = can.next_frame()?;
        let mut next_det = detections.next_frame()?;
        // Both inputs come in time order; merged, so is the recording (a tie: CAN first).
        loop {
            match (&next_can, &next_det) {
                (Some(f), Some((t, _))) if f.time_ns <= *t => {}
                (Some(_), None) => {}
                (_, Some((t, d))) => {
                    rec.detections(*t, d)?;
                    det_span.add(*t);
                    next_det = detections.next_frame()?;
                    continue;
                }
                (None, None) => break,
            }
            if let Some(f) = next_can.take() {
                rec.can(&f)?;
                can_span.add(f.time_ns);
                next_can = can.next_frame()?;
            }
        }
        usable(&can, &detections, can_span, det_span, offset_ns)?;
        let counts = rec.counts();
        rec.finish()?;
        Ok((can_span, det_span, counts))
    })?;
    let c = &can.counts;
    outln!(
        "{}: {} CAN frames ({}), {} detection frames",
        a.out.display(),
        counts.can,
        can_span.describe(),
        counts.detections
    );
    outln!(
        "{}: {} lines, {} frames of {}, {} of other interfaces, {} stamps held (the clock went back), \
         skipped: {}; candump reported {} frames lost",
        log.display(),
        c.lines,
        c.frames,
        can.interface().unwrap_or("-"),
        c.other_interface,
        c.held,
        c.skipped.summary(),
        c.dropped_by_candump
    );
    outln!(
        "{}: {} frames ({}), skipped: {}",
        csv.display(),
        detections.frames,
        det_span.describe(),
        detections.skipped.summary()
    );
    if c.dropped_by_candump > 0 {
        eprintln!(
            "ecoself: warning: {}: candump lost {} frames the daemon may have seen",
            log.display(),
            c.dropped_by_candump
        );
    }
    Ok(())
}

/// Refuses a recording that could not be replayed: an input with nothing usable, or one
/// mostly skipped (more skipped than kept: probably another format), or streams that do not
/// overlap in time (a wrong clock offset, or files of different runs).
fn usable<A: std::io::BufRead, B: std::io::BufRead>(
    can: &CandumpReader<A>,
    det: &DetectionsReader<B>,
    can_span: Span,
    det_span: Span,
    offset_ns: i64,
) -> Result<()> {
    let (log, csv) = (&can.counts.skipped.path, &det.skipped.path);
    let c = &can.counts;
    if c.frames == 0 || c.skipped.total() > c.frames {
        bail!(
            "{}: {} frames of {}, {} of other interfaces, {} lines skipped ({}): not a usable candump -l \
             log; nothing written",
            log.display(),
            c.frames,
            can.interface().unwrap_or("any interface"),
            c.other_interface,
            c.skipped.total(),
            c.skipped.summary()
        );
    }
    if det.frames == 0 || det.skipped.total() > det.frames {
        bail!(
            "{}: {} frames read, {} skipped ({}): not a usable detections CSV; nothing written",
            csv.display(),
            det.frames,
            det.skipped.total(),
            det.skipped.summary()
        );
    }
    let (Some((c0, c1)), Some((d0, d1))) = (can_span.0, det_span.0) else { return Ok(()) };
    if c0 > d1 || d0 > c1 {
        bail!(
            "the streams do not overlap in time: {} has CAN frames at {} (CLOCK_MONOTONIC, its CLOCK_REALTIME \
             stamps minus {offset_ns} ns), {} detections received at {}; a wrong realtime − monotonic offset, or \
             files of different runs; nothing written",
            log.display(),
            can_span.describe(),
            csv.display(),
            det_span.describe()
        );
    }
    Ok(())
}
