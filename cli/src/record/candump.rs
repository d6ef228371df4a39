//! `candump -l` logs: one frame per line, `(SECONDS.FRACTION) IFACE FRAME`, the frame as
//! can-utils' `lib.c` prints it (`snprintf_canframe`) and parses it back (`parse_canframe`):
//! `123#11223344` (3 hex digits: an 11-bit id), `12345678#…` (8 digits: a 29-bit id, or an
//! error frame when `CAN_ERR_FLAG` 0x20000000 is among them: those carry no `CAN_EFF_FLAG`),
//! `123#R` / `123#R5` (a remote frame, with its length), `123##F…` (CAN FD, `F` the flags
//! nibble), an optional `_D` raw DLC after 8 classic bytes and optional `.` between bytes.
//! `candump -x` and python-can add ` R`/` T` (received/sent); `DROPCOUNT:` lines say what
//! candump's own socket lost.

use std::io::BufRead;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use libc::{CAN_EFF_FLAG, CAN_EFF_MASK, CAN_ERR_FLAG, CAN_ERR_MASK, CAN_RTR_FLAG, CAN_SFF_MASK};
use recording::CanFrame;

use super::Skipped;

/// Payload lengths a CAN FD frame can have (the DLC table of ISO 11898-1).
const FD_LENGTHS: [usize; 16] = [0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64];

/// One line of a log.
#[derive(Debug, PartialEq)]
pub enum Line<'a> {
    /// A frame on `iface`; its `time_ns` is the log's CLOCK_REALTIME stamp.
    Frame {
        iface: &'a str,
        frame: CanFrame,
    },
    /// `DROPCOUNT: dropped N CAN frames …`: frames candump's socket lost.
    Dropped(u64),
    Blank,
}

fn hex_digit(c: u8) -> Result<u8, String> {
    (c as char).to_digit(16).map(|d| d as u8).ok_or_else(|| format!("`{}` is no hex digit", c as char))
}

fn hex_number(s: &str) -> Result<u32, String> {
    s.bytes().try_fold(0u32, |acc, c| Ok(acc << 4 | u32::from(hex_digit(c)?)))
}

/// `(SECONDS.MICROS)` or `(SECONDS.NANOS)` (`candump -N`) in nanoseconds.
fn stamp(s: &str) -> Result<u64, String> {
    let bad = || format!("timestamp `{s}`: expected (SECONDS.MICROSECONDS)");
    let inner = s.strip_prefix('(').and_then(|s| s.strip_suffix(')')).ok_or_else(bad)?;
    let (secs, frac) = inner.split_once('.').ok_or_else(bad)?;
    let digits = |t: &str| !t.is_empty() && t.bytes().all(|c| c.is_ascii_digit());
    if !digits(secs) || !digits(frac) || !(frac.len() == 6 || frac.len() == 9) {
        return Err(bad());
    }
    let scale = if frac.len() == 6 { 1_000 } else { 1 };
    let ns = secs
        .parse::<u64>()
        .ok()
        .and_then(|s| s.checked_mul(1_000_000_000))
        .and_then(|s| s.checked_add(frac.parse::<u64>().ok()? * scale));
    ns.ok_or_else(|| format!("timestamp `{s}` is out of range"))
}

/// Payload bytes: hex pairs with optional `.` between them.
fn payload(s: &str, max: usize, kind: &str) -> Result<Vec<u8>, String> {
    let digits: Vec<u8> = s.bytes().filter(|&c| c != b'.').collect();
    if !digits.len().is_multiple_of(2) {
        return Err(format!("data `{s}`: an odd number of hex digits"));
    }
    if digits.len() / 2 > max {
        return Err(format!("{kind} frame with {} data bytes; at most {max}", digits.len() / 2));
    }
    digits.chunks(2).map(|p| Ok(hex_digit(p[0])? << 4 | hex_digit(p[1])?)).collect()
}

/// Splits an optional raw DLC `_D` (9..F, only after 8 classic bytes) off `s`; the frame
/// keeps its 8 bytes (the recording has no field for a raw DLC).
fn strip_raw_dlc(s: &str) -> Result<&str, String> {
    match s.split_once('_') {
        None => Ok(s),
        Some((data, dlc)) => match hex_digit(dlc.as_bytes().first().copied().unwrap_or(b'?')) {
            Ok(9..=15) if dlc.len() == 1 => Ok(data),
            _ => Err(format!("raw DLC `_{dlc}`: expected `_9` … `_F`")),
        },
    }
}

/// The kernel's id word and payload of a frame as candump prints it.
fn frame(s: &str) -> Result<(u32, Vec<u8>), String> {
    let (id, rest) = s.split_once('#').ok_or_else(|| format!("frame `{s}`: no `#` after the identifier"))?;
    let id_word = match id.len() {
        3 => match hex_number(id)? {
            v if v > CAN_SFF_MASK => return Err(format!("identifier {id} exceeds 11 bits")),
            v => v,
        },
        8 => {
            let v = hex_number(id)?;
            if v & CAN_ERR_FLAG != 0 {
                if v & !(CAN_ERR_FLAG | CAN_ERR_MASK) != 0 {
                    return Err(format!("error frame id {id}: flags besides CAN_ERR_FLAG"));
                }
                v
            } else if v > CAN_EFF_MASK {
                return Err(format!("identifier {id} exceeds 29 bits"));
            } else {
                v | CAN_EFF_FLAG
            }
        }
        5 => return Err(format!("CAN XL frame `{s}`: not supported")),
        n => {
            return Err(format!(
                "identifier `{id}`: {n} hex digits; candump writes 3 (standard) or 8 (extended)"
            ))
        }
    };
    let error = id_word & CAN_ERR_FLAG != 0;
    if let Some(rtr) = rest.strip_prefix(['R', 'r']) {
        if error {
            return Err("an error frame cannot be a remote frame".into());
        }
        let raw_dlc = rtr.contains('_');
        let rtr = strip_raw_dlc(rtr)?;
        let len = match rtr.as_bytes() {
            [] => 0,
            [d] => match hex_digit(*d)? {
                len @ 0..=8 => len,
                len => return Err(format!("remote frame length {len}; at most 8")),
            },
            _ => return Err(format!("remote frame `{s}`: expected R and at most one length digit")),
        };
        if raw_dlc && len != 8 {
            return Err("a raw DLC `_D` follows length 8 only".into());
        }
        // The kernel hands a remote frame with its length and zero bytes: so does the import.
        return Ok((id_word | CAN_RTR_FLAG, vec![0; usize::from(len)]));
    }
    if let Some(fd) = rest.strip_prefix('#') {
        if error {
            return Err("an error frame cannot be CAN FD".into());
        }
        let flags =
            fd.as_bytes().first().ok_or_else(|| format!("CAN FD frame `{s}`: no flags nibble after ##"))?;
        hex_digit(*flags).map_err(|e| format!("CAN FD flags: {e}"))?;
        let data = payload(&fd[1..], 64, "CAN FD")?;
        if !FD_LENGTHS.contains(&data.len()) {
            return Err(format!("CAN FD frame with {} data bytes: no CAN FD length", data.len()));
        }
        return Ok((id_word, data));
    }
    let data = strip_raw_dlc(rest)?;
    let data = payload(data, 8, "classic CAN")?;
    if data.len() < 8 && rest.contains('_') {
        return Err("a raw DLC `_D` follows 8 data bytes only".into());
    }
    Ok((id_word, data))
}

/// Parses one line (without its newline).
pub fn parse_line(line: &str) -> Result<Line<'_>, String> {
    let line = line.trim_end();
    if line.is_empty() {
        return Ok(Line::Blank);
    }
    if let Some(rest) = line.strip_prefix("DROPCOUNT:") {
        let n = rest.split_whitespace().nth(1).and_then(|n| n.parse().ok());
        return n
            .map(Line::Dropped)
            .ok_or_else(|| format!("`{line}`: expected DROPCOUNT: dropped N CAN frames"));
    }
    let mut tokens = line.split_ascii_whitespace();
    let time_ns = stamp(tokens.next().unwrap_or_default())?;
    let (Some(iface), Some(f)) = (tokens.next(), tokens.next()) else {
        return Err(format!("`{line}`: expected (SECONDS.MICROSECONDS) INTERFACE ID#DATA"));
    };
    match tokens.next() {
        None | Some("R" | "T") => {}
        Some(other) => return Err(format!("`{other}` after the frame: expected nothing, R or T")),
    }
    if let Some(extra) = tokens.next() {
        return Err(format!("`{extra}` after the frame"));
    }
    let (id_word, data) = frame(f)?;
    Ok(Line::Frame { iface, frame: CanFrame::new(id_word, &data, time_ns) })
}

/// What a log held besides the frames read.
#[derive(Debug)]
pub struct LogCounts {
    pub lines: u64,
    pub frames: u64,
    /// Frames of interfaces other than `--interface`.
    pub other_interface: u64,
    /// Frames candump reported lost (`DROPCOUNT:`).
    pub dropped_by_candump: u64,
    /// Frames stamped before the frame ahead of them, given that frame's stamp.
    pub held: u64,
    pub skipped: Skipped,
}

/// Reads a log's frames in order, converted to CLOCK_MONOTONIC, skipping (and counting) the
/// lines that cannot be used.
pub struct CandumpReader<R> {
    path: PathBuf,
    input: R,
    buf: Vec<u8>,
    /// The interface whose frames are read: `--interface`, or the first one seen.
    interface: Option<String>,
    chosen: bool,
    /// CLOCK_REALTIME − CLOCK_MONOTONIC, ns.
    offset_ns: i64,
    last_ns: Option<u64>,
    pub counts: LogCounts,
}

impl<R: BufRead> CandumpReader<R> {
    pub fn new(path: &Path, input: R, interface: Option<String>, realtime_minus_monotonic_ns: i64) -> Self {
        Self {
            path: path.to_path_buf(),
            input,
            buf: Vec::new(),
            chosen: interface.is_some(),
            interface,
            offset_ns: realtime_minus_monotonic_ns,
            last_ns: None,
            counts: LogCounts {
                lines: 0,
                frames: 0,
                other_interface: 0,
                dropped_by_candump: 0,
                held: 0,
                skipped: Skipped::new(path),
            },
        }
    }

    /// The interface whose frames were read (`None` before the first frame).
    pub fn interface(&self) -> Option<&str> {
        self.interface.as_deref()
    }

    /// The next usable frame, its time CLOCK_MONOTONIC ns. Fails on what makes the log
    /// unusable as a whole: a read error, a second interface with no `--interface` chosen,
    /// a stamp the offset puts before monotonic zero.
    pub fn next_frame(&mut self) -> Result<Option<CanFrame>> {
        loop {
            self.buf.clear();
            let n = self
                .input
                .read_until(b'\n', &mut self.buf)
                .with_context(|| format!("cannot read {}", self.path.display()))?;
            if n == 0 {
                return Ok(None);
            }
            self.counts.lines += 1;
            let at = self.counts.lines;
            let Ok(text) = std::str::from_utf8(&self.buf) else {
                self.counts.skipped.add(at, "malformed", "not UTF-8 text");
                continue;
            };
            let (iface, mut frame) = match parse_line(text) {
                Ok(Line::Frame { iface, frame }) => (iface, frame),
                Ok(Line::Dropped(n)) => {
                    self.counts.dropped_by_candump += n;
                    continue;
                }
                Ok(Line::Blank) => continue,
                Err(reason) => {
                    self.counts.skipped.add(at, "malformed", &reason);
                    continue;
                }
            };
            match &self.interface {
                Some(chosen) if chosen == iface => {}
                Some(_) if self.chosen => {
                    self.counts.other_interface += 1;
                    continue;
                }
                Some(first) => bail!(
                    "{}:{at}: a frame of interface `{iface}` in a log of `{first}`: choose one with --interface",
                    self.path.display()
                ),
                None => self.interface = Some(iface.to_owned()),
            }
            let monotonic = i128::from(frame.time_ns) - i128::from(self.offset_ns);
            let Ok(monotonic) = u64::try_from(monotonic) else {
                bail!(
                    "{}:{at}: the stamp minus realtime − monotonic = {} ns is before CLOCK_MONOTONIC zero: \
                     the offset does not belong to this log",
                    self.path.display(),
                    self.offset_ns
                );
            };
            // The lines are in the kernel's receive order, so a stamp before the previous
            // frame's is the logging machine's realtime clock stepped back, not a frame out of
            // order: the frame keeps its place and takes the previous stamp, as the daemon's
            // driver does with its own conversion (`drivers::clock::RealtimeToMonotonic`), so
            // an import and a recording of the same run hold the same frames.
            let monotonic = match self.last_ns.filter(|&last| monotonic < last) {
                Some(last) => {
                    self.counts.held += 1;
                    if self.counts.held <= Skipped::SHOWN {
                        eprintln!(
                            "ecoself: warning: {}:{at}: stamp {:.6} s before the previous frame's: \
                             given the previous frame's stamp (the realtime clock went back)",
                            self.path.display(),
                            (last - monotonic) as f64 * 1e-9
                        );
                    }
                    last
                }
                None => monotonic,
            };
            self.last_ns = Some(monotonic);
            frame.time_ns = monotonic;
            self.counts.frames += 1;
            return Ok(Some(frame));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one(line: &str) -> (u32, Vec<u8>, u64) {
        match parse_line(line).unwrap() {
            Line::Frame { iface, frame } => {
                assert_eq!(iface, "can0");
                (frame.id_word, frame.payload().to_vec(), frame.time_ns)
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn frames_read_as_can_utils_writes_them() {
        assert_eq!(
            one("(1765800000.000001) can0 181#0A0B0c"),
            (0x181, vec![10, 11, 12], 1_765_800_000_000_001_000)
        );
        assert_eq!(
            one("(0000000012.123456789) can0 12345678#"),
            (0x1234_5678 | CAN_EFF_FLAG, vec![], 12_123_456_789)
        );
        // Eight digits below 0x800 are still an extended id.
        assert_eq!(one("(1.000000) can0 00000181#01").0, 0x181 | CAN_EFF_FLAG);
        assert_eq!(one("(1.000000) can0 123#R").0, 0x123 | CAN_RTR_FLAG);
        assert_eq!(one("(1.000000) can0 123#R5").1, vec![0; 5]);
        assert_eq!(one("(1.000000) can0 123#R8_C").1, vec![0; 8]);
        assert!(one("(1.000000) can0 123##5").1.is_empty());
        let fd = one("(1.000000) can0 1FFFFFFF##1000102030405060708090A0B");
        assert_eq!((fd.0, fd.1.len(), fd.1[11]), (0x1FFF_FFFF | CAN_EFF_FLAG, 12, 0x0B));
        assert_eq!(one("(1.000000) can0 20000080#0000000000000000 R").0, CAN_ERR_FLAG | 0x80);
        assert_eq!(one("(1.000000) can0 181#11.22.33 T").1, vec![0x11, 0x22, 0x33]);
        assert_eq!(one("(1.000000) can0 181#0102030405060708_9").1, (1..=8).collect::<Vec<u8>>());
        assert_eq!(
            parse_line("DROPCOUNT: dropped 3 CAN frames on 'can0' socket (total drops 7)"),
            Ok(Line::Dropped(3))
        );
        assert_eq!(parse_line("  \r\n"), Ok(Line::Blank));
    }

    #[test]
    fn every_malformed_line_says_why() {
        let fd = |bytes: usize| format!("(1.000000) can0 181##0{}", "00".repeat(bytes));
        let cases = [
            ("(1.000000) can0".to_owned(), "expected (SECONDS.MICROSECONDS) INTERFACE ID#DATA"),
            ("1.000000 can0 181#00".into(), "timestamp `1.000000`"),
            ("(1.0001) can0 181#00".into(), "timestamp `(1.0001)`"),
            ("(1.000000) can0 181#0G".into(), "`G` is no hex digit"),
            ("(1.000000) can0 181#012".into(), "odd number of hex digits"),
            (
                "(1.000000) can0 181#010203040506070809".into(),
                "classic CAN frame with 9 data bytes; at most 8",
            ),
            (fd(65), "CAN FD frame with 65 data bytes; at most 64"),
            (fd(9), "9 data bytes: no CAN FD length"),
            ("(1.000000) can0 1810#00".into(), "4 hex digits"),
            ("(1.000000) can0 800#00".into(), "exceeds 11 bits"),
            ("(1.000000) can0 C0000181#00".into(), "exceeds 29 bits"),
            ("(1.000000) can0 00181#80:00:11223344#00".into(), "CAN XL"),
            ("(1.000000) can0 123#R9".into(), "remote frame length 9"),
            ("(1.000000) can0 123#R5_9".into(), "follows length 8 only"),
            ("(1.000000) can0 20000004#R".into(), "cannot be a remote frame"),
            ("(1.000000) can0 181#0102_9".into(), "follows 8 data bytes only"),
            ("(1.000000) can0 181#01 X".into(), "`X` after the frame"),
        ];
        for (line, reason) in cases {
            let e = parse_line(&line).unwrap_err();
            assert!(e.contains(reason), "{line}: {e}");
        }
    }

    fn read_all(log: &str, interface: Option<&str>, offset: i64) -> Result<(Vec<CanFrame>, LogCounts)> {
        let mut r = CandumpReader::new(Path::new("t.log"), log.as_bytes(), interface.map(Into::into), offset);
        let mut frames = Vec::new();
        while let Some(f) = r.next_frame()? {
            frames.push(f);
        }
        Ok((frames, r.counts))
    }

    #[test]
    fn the_reader_converts_stamps_skips_garbage_and_holds_backward_times() {
        let log = "(100.000001) can0 181#01\nrubbish\n(100.000002) can1 181#02\n(100.000000) can0 181#03\n\
                   DROPCOUNT: dropped 2 CAN frames on 'can0' socket (total drops 2)\n(100.000003) can0 181#04\n";
        let (frames, counts) = read_all(log, Some("can0"), 90_000_000_000).unwrap();
        let got: Vec<_> = frames.iter().map(|f| (f.time_ns, f.payload()[0])).collect();
        assert_eq!(got, [(10_000_001_000, 1), (10_000_001_000, 3), (10_000_003_000, 4)], "a stamp back held");
        assert_eq!(
            (counts.lines, counts.frames, counts.other_interface, counts.dropped_by_candump, counts.held),
            (6, 3, 1, 2, 1)
        );
        assert_eq!(counts.skipped.total(), 1);
        assert_eq!(counts.skipped.summary(), "malformed: 1");
        // A second interface with none chosen, and an offset that does not fit, are fatal.
        let e = read_all(log, None, 0).unwrap_err().to_string();
        assert!(e.contains("t.log:3: a frame of interface `can1` in a log of `can0`"), "{e}");
        let e = read_all(log, Some("can0"), 200_000_000_000).unwrap_err().to_string();
        assert!(e.contains("t.log:1: ") && e.contains("before CLOCK_MONOTONIC zero"), "{e}");
    }

    #[test]
    fn every_frame_in_the_log_table_of_recording_md_reads() {
        let doc = include_str!("../../../docs/recording.md");
        let start = doc.find("### The log").expect("docs/recording.md: ### The log");
        let section = &doc[start..start + doc[start..].find("\n### ").unwrap()];
        let mut n = 0;
        for row in section.lines().filter(|l| l.starts_with("| `")) {
            let cell = row.split('|').nth(1).unwrap();
            for frame in cell.split(", ").map(|f| f.trim().trim_matches('`')) {
                let line = format!("(1765800000.000001) can0 {frame}");
                assert!(
                    matches!(parse_line(&line), Ok(Line::Frame { .. })),
                    "{line}: {:?}",
                    parse_line(&line)
                );
                n += 1;
            }
        }
        assert_eq!(n, 7);
    }
}
