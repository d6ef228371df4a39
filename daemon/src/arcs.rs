//! Finds the paper's CPA arcs in the stream: a sample at the home pose is `Home`, one where
//! exactly one joint has left home is on that joint's arc, anything else is a refinement
//! (`Random`) sample. Also says which poses a from-scratch calibration still needs.

use calib::samples::Tag;

/// The tagger.
#[derive(Clone, Debug)]
pub struct ArcTagger {
    home: Option<Vec<f64>>,
    tolerance: f64,
}

impl ArcTagger {
    /// `home`: the home readings, or `None` to take the first sample's.
    pub fn new(home: Option<Vec<f64>>, tolerance: f64) -> Self {
        Self { home, tolerance }
    }

    pub fn home(&self) -> Option<&[f64]> {
        self.home.as_deref()
    }

    /// The tag of a sample at readings `q`.
    pub fn tag(&mut self, q: &[f64]) -> Tag {
        let home = self.home.get_or_insert_with(|| q.to_vec());
        let mut moved =
            q.iter().zip(home.iter()).enumerate().filter(|(_, (a, b))| (*a - *b).abs() > self.tolerance);
        match (moved.next(), moved.next()) {
            (None, _) => Tag::Home,
            (Some((j, _)), None) => Tag::Arc(j),
            _ => Tag::Random,
        }
    }
}

/// What a first calibration still lacks.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Needs {
    pub home: bool,
    /// `(joint, samples missing)` for every joint whose arc is short.
    pub arcs: Vec<(usize, usize)>,
    pub random: usize,
}

impl Needs {
    /// From the tags of the buffered samples.
    pub fn of<'a>(
        tags: impl Iterator<Item = &'a Tag>,
        joints: usize,
        per_arc: usize,
        random: usize,
    ) -> Needs {
        let (mut home, mut arcs, mut rand) = (0, vec![0; joints], 0);
        for t in tags {
            match t {
                Tag::Home => home += 1,
                Tag::Arc(j) if *j < joints => arcs[*j] += 1,
                _ => rand += 1,
            }
        }
        Needs {
            home: home == 0,
            arcs: arcs
                .iter()
                .enumerate()
                .filter(|(_, n)| **n < per_arc)
                .map(|(j, n)| (j, per_arc - n))
                .collect(),
            random: random.saturating_sub(rand),
        }
    }

    pub fn satisfied(&self) -> bool {
        !self.home && self.arcs.is_empty() && self.random == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_follow_which_joints_left_home() {
        let mut t = ArcTagger::new(None, 1e-3);
        assert_eq!(t.tag(&[0.1, 0.2, 0.3]), Tag::Home);
        assert_eq!(t.tag(&[0.1005, 0.2, 0.3]), Tag::Home);
        assert_eq!(t.tag(&[0.1, 0.5, 0.3]), Tag::Arc(1));
        assert_eq!(t.tag(&[0.4, 0.5, 0.3]), Tag::Random);
        assert_eq!(t.home(), Some(&[0.1, 0.2, 0.3][..]));
    }

    #[test]
    fn needs_count_what_is_missing() {
        let tags = [Tag::Home, Tag::Arc(0), Tag::Arc(0), Tag::Arc(1), Tag::Random];
        let n = Needs::of(tags.iter(), 3, 2, 3);
        assert_eq!(n, Needs { home: false, arcs: vec![(1, 1), (2, 2)], random: 2 });
        assert!(!n.satisfied());
        assert!(Needs::of(tags.iter(), 1, 2, 1).satisfied());
    }
}
