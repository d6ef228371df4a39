//! The bounded sample buffer. A robot at work repeats the same few poses for hours; keeping
//! only the newest samples would fill the buffer with one pose and lose what the rest of the
//! workspace taught. So a new sample always enters (it reflects the robot as it is now) and,
//! when the buffer is full, a sample of the most numerous kind goes (kinds: home, each
//! joint's CPA arc, other poses), so no kind a first calibration needs is crowded out: within
//! the new sample's own kind, its nearest neighbour in joint space (dense regions are thinned,
//! rarely visited poses survive); within another kind, that kind's oldest sample.

use calib::samples::{Sample, Tag};

/// A sample with its place in the stream.
#[derive(Clone, Debug, PartialEq)]
pub struct Entry {
    /// Sequence number, increasing by one per sample formed since the buffer was created.
    pub seq: u64,
    /// Capture time, CLOCK_MONOTONIC ns.
    pub time_ns: u64,
    pub sample: Sample,
}

/// A change to the buffer, as the state directory's journal records it (`crate::persist`):
/// replayed in order on the last snapshot, the changes give the buffer back exactly,
/// whatever the eviction rule chose.
#[derive(Clone, Debug, PartialEq)]
pub enum Change {
    Added(Entry),
    /// The entry with this sequence number was evicted.
    Evicted(u64),
    /// Entries before this sequence number were dropped ([`SampleBuffer::forget_before`]).
    ForgotBefore(u64),
}

impl Change {
    /// Applies this change to `entries` (in sequence order) with their next sequence number
    /// `next`; idempotent, so a journal replayed over a snapshot that already holds some of
    /// its changes gives the same entries (an entry added before `next` is already in, or
    /// was evicted since).
    pub fn apply(&self, entries: &mut Vec<Entry>, next: &mut u64) {
        match self {
            Change::Added(e) if e.seq >= *next => {
                entries.push(e.clone());
                *next = e.seq + 1;
            }
            Change::Added(_) => {}
            Change::Evicted(seq) => entries.retain(|e| e.seq != *seq),
            Change::ForgotBefore(from) => entries.retain(|e| e.seq >= *from),
        }
    }
}

/// The buffer.
#[derive(Clone, Debug)]
pub struct SampleBuffer {
    capacity: usize,
    entries: Vec<Entry>,
    next_seq: u64,
    /// Since the state directory last took them ([`SampleBuffer::take_changes`]).
    changes: Vec<Change>,
}

impl SampleBuffer {
    pub fn new(capacity: usize) -> Self {
        Self { capacity, entries: Vec::with_capacity(capacity), next_seq: 0, changes: Vec::new() }
    }

    /// A buffer resumed from persisted entries; `next_seq` continues after the largest.
    pub fn restore(capacity: usize, mut entries: Vec<Entry>, next_seq: u64) -> Self {
        entries.sort_by_key(|e| e.seq);
        let floor = entries.last().map_or(0, |e| e.seq + 1);
        let mut b = Self { capacity, entries, next_seq: next_seq.max(floor), changes: Vec::new() };
        while b.entries.len() > capacity {
            let e = b.entries.remove(0);
            b.changes.push(Change::Evicted(e.seq));
        }
        b
    }

    /// Adds `sample`, returns its sequence number.
    pub fn push(&mut self, time_ns: u64, sample: Sample) -> u64 {
        let seq = self.next_seq;
        self.next_seq += 1;
        if self.entries.len() == self.capacity {
            let victim = self.victim(&sample);
            let e = self.entries.remove(victim);
            self.changes.push(Change::Evicted(e.seq));
        }
        let e = Entry { seq, time_ns, sample };
        self.changes.push(Change::Added(e.clone()));
        self.entries.push(e);
        seq
    }

    /// Index of the entry `new` replaces in a full buffer.
    fn victim(&self, new: &Sample) -> usize {
        // Counts per kind in first-seen order (deterministic ties).
        let mut counts: Vec<(Tag, usize)> = Vec::new();
        for e in &self.entries {
            match counts.iter_mut().find(|(t, _)| *t == e.sample.tag) {
                Some((_, n)) => *n += 1,
                None => counts.push((e.sample.tag, 1)),
            }
        }
        let (tag, _) =
            counts.into_iter().max_by_key(|&(t, n)| (n, t == new.tag)).expect("a full buffer has entries");
        let mut of_kind = self.entries.iter().enumerate().filter(|(_, e)| e.sample.tag == tag);
        if tag == new.tag {
            of_kind
                .min_by(|a, b| distance2(&a.1.sample.q, &new.q).total_cmp(&distance2(&b.1.sample.q, &new.q)))
                .map(|(i, _)| i)
                .expect("the kind has entries")
        } else {
            of_kind.next().map(|(i, _)| i).expect("the kind has entries")
        }
    }

    /// Entries in sequence order.
    pub fn entries(&self) -> &[Entry] {
        &self.entries
    }

    /// Entries with `seq >= from`, in order.
    pub fn since(&self, from: u64) -> &[Entry] {
        let start = self.entries.partition_point(|e| e.seq < from);
        &self.entries[start..]
    }

    /// Drops entries before `from` (data of a robot that has since changed).
    pub fn forget_before(&mut self, from: u64) {
        self.entries.retain(|e| e.seq >= from);
        self.changes.push(Change::ForgotBefore(from));
    }

    /// The changes since the last call, for the journal.
    pub fn take_changes(&mut self) -> Vec<Change> {
        std::mem::take(&mut self.changes)
    }

    /// How many changes wait for the journal.
    pub fn pending_changes(&self) -> usize {
        self.changes.len()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Sequence number the next sample gets.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }
}

fn distance2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(tag: Tag, q: f64) -> Sample {
        Sample {
            tag,
            q: vec![q, 0.0],
            point: None,
            pixels: vec![],
            approach: Vec::new(),
            pixel_sigma: Vec::new(),
        }
    }

    #[test]
    fn rare_pose_survives_a_flood_of_one_pose() {
        let mut b = SampleBuffer::new(10);
        b.push(0, sample(Tag::Random, 2.0));
        for i in 0..1000 {
            b.push(i, sample(Tag::Random, (i % 3) as f64 * 1e-3));
        }
        assert_eq!(b.len(), 10);
        assert!(b.entries().iter().any(|e| e.sample.q[0] == 2.0), "the one far pose was evicted");
        // The newest always enters.
        assert_eq!(b.entries().last().unwrap().seq, 1000);
        assert_eq!(b.next_seq(), 1001);
    }

    #[test]
    fn no_kind_a_calibration_needs_is_crowded_out() {
        let mut b = SampleBuffer::new(10);
        b.push(0, sample(Tag::Home, 0.0));
        for i in 0..3 {
            b.push(0, sample(Tag::Arc(0), 0.1 * (i + 1) as f64));
        }
        // A flood of other poses replaces other poses only.
        for i in 0..100 {
            b.push(0, sample(Tag::Random, 0.5 + i as f64 * 1e-4));
        }
        let count = |b: &SampleBuffer, t: Tag| b.entries().iter().filter(|e| e.sample.tag == t).count();
        assert_eq!((count(&b, Tag::Home), count(&b, Tag::Arc(0)), count(&b, Tag::Random)), (1, 3, 6));
        // Arc samples now take room from the most numerous kind, never the one home sample.
        for i in 0..20 {
            b.push(0, sample(Tag::Arc(1), 0.01 * i as f64));
        }
        assert_eq!(count(&b, Tag::Home), 1);
        assert_eq!(count(&b, Tag::Arc(0)), 3);
        assert!(count(&b, Tag::Arc(1)) >= 3 && count(&b, Tag::Random) >= 3, "{:?}", b.entries());
    }

    #[test]
    fn since_and_forget_use_sequence_numbers() {
        let mut b = SampleBuffer::new(100);
        for i in 0..10 {
            b.push(i, sample(Tag::Random, i as f64));
        }
        assert_eq!(b.since(7).len(), 3);
        b.forget_before(4);
        assert_eq!(b.entries().first().unwrap().seq, 4);
        let r = SampleBuffer::restore(100, b.entries().to_vec(), 0);
        assert_eq!(r.next_seq(), 10);
    }

    #[test]
    fn the_changes_replayed_on_an_older_snapshot_give_the_buffer_back() {
        let mut b = SampleBuffer::new(8);
        for i in 0..5 {
            b.push(i, sample(Tag::Random, i as f64));
        }
        let (snapshot, snapshot_next) = (b.entries().to_vec(), b.next_seq());
        b.take_changes();
        for i in 5..40 {
            b.push(
                i,
                sample(if i.is_multiple_of(7) { Tag::Home } else { Tag::Random }, (i % 5) as f64 * 0.1),
            );
            if i == 30 {
                b.forget_before(20);
            }
        }
        let changes = b.take_changes();
        assert!(changes.iter().any(|c| matches!(c, Change::Evicted(_))), "evictions happened");
        let (mut entries, mut next) = (snapshot.clone(), snapshot_next);
        for c in &changes {
            c.apply(&mut entries, &mut next);
        }
        assert_eq!((entries.as_slice(), next), (b.entries(), b.next_seq()));
        // Idempotent: replaying again, or over the newer buffer itself, changes nothing.
        for c in &changes {
            c.apply(&mut entries, &mut next);
        }
        assert_eq!(entries.as_slice(), b.entries());
        assert!(b.take_changes().is_empty());
    }
}
