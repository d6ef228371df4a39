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
        self.home.get_or_insert_with(|| q.to_vec());
        self.peek(q)
    }

    /// The tag a sample at `q` would get, without taking it as home when none is known yet
    /// (then it would be home).
    pub fn peek(&self, q: &[f64]) -> Tag {
        let Some(home) = &self.home else { return Tag::Home };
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

    /// The pose a controller should drive next to fill these needs soonest: home first, then
    /// the first short arc, at the one of its [`arc_targets`] farthest from every reading
    /// already on the arc (`visited[j]`), then anywhere.
    pub fn next_pose(
        &self,
        home: Option<&[f64]>,
        visited: &[Vec<f64>],
        ranges: &[(f64, f64)],
        per_arc: usize,
    ) -> Pose {
        if self.home {
            return Pose::Home(home.map(<[f64]>::to_vec));
        }
        if let (Some(&(joint, _)), Some(home)) = (self.arcs.first(), home) {
            let (lo, hi) = ranges[joint];
            let seen = visited.get(joint).map_or(&[][..], Vec::as_slice);
            let clearance = |a: f64| seen.iter().map(|v| (v - a).abs()).fold(f64::INFINITY, f64::min);
            let target = arc_targets(lo, hi, home[joint], per_arc)
                .into_iter()
                .max_by(|a, b| clearance(*a).total_cmp(&clearance(*b)))
                .expect("at least two targets");
            let mut q = home.to_vec();
            q[joint] = target;
            return Pose::Arc { joint, q };
        }
        if self.random > 0 {
            return Pose::Anywhere;
        }
        Pose::Nothing
    }
}

/// At least `per_arc` targets evenly spread over `[lo, hi]`, none within a quarter spacing
/// of `home`: the `per_arc` of the grid, or where one of those is near home the grid of
/// `per_arc + 1` without any near home (at most one is). Why: a target at home is home, a
/// sample there is tagged `Home`, not on the arc, and the arc would ask for it for ever
/// (an odd `per_arc` over a range centred on home did: the middle target).
fn arc_targets(lo: f64, hi: f64, home: f64, per_arc: usize) -> Vec<f64> {
    let grid = |n: usize| -> Vec<f64> {
        let spacing = (hi - lo) / (n - 1) as f64;
        (0..n).map(|k| lo + spacing * k as f64).filter(|t| (t - home).abs() >= spacing / 4.0).collect()
    };
    let n = per_arc.max(2);
    let targets = grid(n);
    if targets.len() == n {
        targets
    } else {
        grid(n + 1)
    }
}

/// The next pose wanted for a first calibration.
#[derive(Clone, Debug, PartialEq)]
pub enum Pose {
    Nothing,
    /// The home pose (its readings, if configured or seen).
    Home(Option<Vec<f64>>),
    /// `joint` alone moved to `q[joint]`, the others at home.
    Arc {
        joint: usize,
        q: Vec<f64>,
    },
    /// Any pose with several joints away from home.
    Anywhere,
    /// Every joint to `q`: the pose away from home a provisional fit is least sure of
    /// (`crate::proposal`).
    Proposed {
        q: Vec<f64>,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_arc_never_asks_for_home_so_an_odd_count_over_a_centred_range_fills() {
        // Five targets over a range centred on home: the middle one would be home.
        let (home, ranges) = (vec![0.5, 0.0], vec![(0.0, 1.0), (-1.0, 1.0)]);
        let mut tagger = ArcTagger::new(Some(home.clone()), 1e-3);
        let mut visited: Vec<Vec<f64>> = vec![Vec::new(); 2];
        let mut tags = vec![Tag::Home];
        for _ in 0..5 {
            let needs = Needs::of(tags.iter(), 2, 5, 0);
            let Pose::Arc { joint: 0, q } = needs.next_pose(Some(&home), &visited, &ranges, 5) else {
                panic!("joint 0's arc first")
            };
            tags.push(tagger.tag(&q));
            visited[0].push(q[0]);
        }
        assert_eq!(&tags[1..], &[Tag::Arc(0); 5], "{visited:?}");
        let mut distinct = visited[0].clone();
        distinct.sort_by(f64::total_cmp);
        distinct.dedup();
        assert_eq!(distinct.len(), 5, "five poses, not one twice: {visited:?}");
        assert_eq!(Needs::of(tags.iter(), 2, 5, 0).arcs, vec![(1, 5)]);
        // Where no target is at home, the grid is `per_arc` wide, ends included.
        assert_eq!(arc_targets(0.0, 1.0, 0.3, 3), vec![0.0, 0.5, 1.0]);
        assert_eq!(arc_targets(0.0, 1.0, 0.5, 3), vec![0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]);
    }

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

    #[test]
    fn the_next_pose_is_home_then_the_widest_gap_on_the_first_short_arc_then_anywhere() {
        let ranges = [(-1.0, 1.0), (0.0, 2.0)];
        let all = Needs { home: true, arcs: vec![(0, 5), (1, 5)], random: 3 };
        assert_eq!(all.next_pose(None, &[], &ranges, 5), Pose::Home(None));
        let home = [0.0, 1.0];
        let arcs = Needs { home: false, ..all.clone() };
        // Targets on joint 0: -1, -0.5, 0, 0.5, 1; readings near -1 and 0 were seen.
        let visited = vec![vec![-0.98, 0.01, 0.02], vec![]];
        assert_eq!(
            arcs.next_pose(Some(&home), &visited, &ranges, 5),
            Pose::Arc { joint: 0, q: vec![1.0, 1.0] }
        );
        let second = Needs { arcs: vec![(1, 2)], ..arcs.clone() };
        let Pose::Arc { joint: 1, q } = second.next_pose(Some(&home), &visited, &ranges, 5) else {
            panic!("joint 2's arc")
        };
        assert_eq!(q[0], 0.0, "the other joints stay home");
        let random = Needs { arcs: vec![], ..arcs };
        assert_eq!(random.next_pose(Some(&home), &visited, &ranges, 5), Pose::Anywhere);
        assert_eq!(Needs::default().next_pose(Some(&home), &visited, &ranges, 5), Pose::Nothing);
    }
}
