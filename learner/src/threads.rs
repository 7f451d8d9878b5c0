//! How many threads libtorch's CPU ops get: a fixed count, or `auto`, which measures.
//!
//! Why measure instead of deriving a count from the cores: on the 2-core AMD EPYC a second
//! thread made whole runs 19-23 % faster while the other core was otherwise free, and the
//! updates 2.5x slower (47 against 120 per second) while a busy loop kept that core busy (4.5x
//! on the AMX Xeon: 33.5 against ~150; learner README).
//! libgomp splits each op between its threads and waits for all of them, so a worker that the
//! scheduler preempts stalls the op until it runs again. What the neighbours take (an expert
//! that drives most steps early in a run, a second run on the same machine) is not known at
//! start and changes during a run.
//!
//! So `auto` times every update and, every [`PROBE_EVERY`] of update time, runs the counts next
//! to the current one on [`ladder`] for a short window each, right after a window of the current
//! count so that the machine's drift cancels. It moves to a neighbour only if that was at least
//! [`SWITCH_MARGIN`] faster, and gives up on a neighbour early when it is far slower, so that a
//! probe of a count that collapses costs a few updates, not a window.
//!
//! A different thread count changes the order of libtorch's parallel sums, so an `auto` run is
//! not bit-for-bit repeatable; a fixed count is.

use std::fmt;
use std::str::FromStr;
use std::time::Duration;

/// `LearnerConfig::threads`: a number of threads, or `"auto"` (TOML, JSON and `--threads`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    /// Always this many threads (>= 1): the setting under which a run repeats bit for bit.
    Fixed(usize),
    /// Start at one thread, time the updates and move between the counts of [`ladder`] (see the
    /// module).
    Auto,
}

impl fmt::Display for Threads {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Fixed(n) => write!(f, "{n}"),
            Self::Auto => f.write_str("auto"),
        }
    }
}

/// `--threads` got something other than a count >= 1 or `auto`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("threads must be a count >= 1 or \"auto\", not {0:?}")]
pub struct ThreadsError(String);

impl FromStr for Threads {
    type Err = ThreadsError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Self::Auto),
            _ => match s.parse::<usize>() {
                Ok(n) if n >= 1 => Ok(Self::Fixed(n)),
                _ => Err(ThreadsError(s.to_string())),
            },
        }
    }
}

impl serde::Serialize for Threads {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Fixed(n) => s.serialize_u64(*n as u64),
            Self::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> serde::Deserialize<'de> for Threads {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = Threads;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a thread count >= 1 or \"auto\"")
            }
            fn visit_u64<E: serde::de::Error>(self, n: u64) -> Result<Threads, E> {
                self.visit_str(&n.to_string())
            }
            fn visit_i64<E: serde::de::Error>(self, n: i64) -> Result<Threads, E> {
                self.visit_str(&n.to_string())
            }
            fn visit_str<E: serde::de::Error>(self, s: &str) -> Result<Threads, E> {
                s.parse().map_err(E::custom)
            }
        }
        d.deserialize_any(Visitor)
    }
}

/// Update time between two rounds of probes.
pub const PROBE_EVERY: Duration = Duration::from_secs(30);
/// Updates in one timing window: ~0.4 s at 100 updates/s, short against [`PROBE_EVERY`].
pub const WINDOW_UPDATES: u32 = 40;
/// A neighbour replaces the current count only if its window's mean was this much faster.
pub const SWITCH_MARGIN: f64 = 0.05;
/// A probe stops after this many updates if they took [`ABORT_RATIO`] times the reference.
const ABORT_AFTER: u32 = 8;
const ABORT_RATIO: f64 = 1.5;
/// The first updates allocate and fault pages in; they are not timed.
const WARM_UP_UPDATES: u32 = 20;

/// The counts `auto` chooses among for `cores` usable cores: 1, 2, 4, ... and `cores`.
pub fn ladder(cores: usize) -> Vec<usize> {
    let cores = cores.max(1);
    let mut rungs: Vec<usize> = std::iter::successors(Some(1usize), |n| n.checked_mul(2))
        .take_while(|&n| n < cores)
        .collect();
    rungs.push(cores);
    rungs
}

/// The cores this process may run on (affinity and cgroup quota included).
pub fn usable_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Sums update times.
#[derive(Debug, Clone, Copy, Default)]
struct Window {
    updates: u32,
    total: Duration,
}

impl Window {
    fn add(&mut self, t: Duration) {
        self.updates += 1;
        self.total += t;
    }

    fn mean(&self) -> Duration {
        self.total / self.updates.max(1)
    }
}

#[derive(Debug, Clone)]
enum Phase {
    WarmUp {
        left: u32,
    },
    /// Running the best count until this much more update time has passed.
    Exploit {
        left: Duration,
    },
    /// Timing the best count right before its neighbours are tried.
    Reference {
        window: Window,
        came_from: Option<usize>,
    },
    /// Timing the rung `rung`; `queue` holds the neighbours still to try.
    Probe {
        reference: Duration,
        rung: usize,
        window: Window,
        queue: Vec<usize>,
        /// (rung, mean update time) of each neighbour timed to the end of its window.
        timed: Vec<(usize, Duration)>,
    },
}

/// A change of the thread count that `auto` made, and the means it was based on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Switch {
    /// The thread count before the move.
    pub from: usize,
    /// The thread count after the move.
    pub to: usize,
    /// Mean update time at `from` in the reference window just before the probes.
    pub from_mean: Duration,
    /// Mean update time at `to` in its probe window, more than [`SWITCH_MARGIN`] (5 %) below
    /// `from_mean`.
    pub to_mean: Duration,
}

/// The state of `threads = "auto"`: feed it each update's time, apply the count it returns.
#[derive(Debug, Clone)]
pub struct ThreadTuner {
    ladder: Vec<usize>,
    /// Index into `ladder` of the count in use now.
    current: usize,
    /// Index of the count that won the last round.
    best: usize,
    phase: Phase,
    updates_at: Vec<u64>,
    switches: Vec<Switch>,
}

impl ThreadTuner {
    /// Starts at one thread, the count that is never slow, and tries more after the warm-up.
    pub fn new(cores: usize) -> Self {
        let ladder = ladder(cores);
        Self {
            updates_at: vec![0; ladder.len()],
            ladder,
            current: 0,
            best: 0,
            phase: Phase::WarmUp {
                left: WARM_UP_UPDATES,
            },
            switches: Vec::new(),
        }
    }

    /// The thread count the next update should run with.
    pub fn threads(&self) -> usize {
        self.ladder[self.current]
    }

    /// The counts this tuner chooses among.
    pub fn ladder(&self) -> &[usize] {
        &self.ladder
    }

    /// (thread count, updates timed at it), for each count of the ladder.
    pub fn updates_at(&self) -> impl Iterator<Item = (usize, u64)> + '_ {
        self.ladder
            .iter()
            .copied()
            .zip(self.updates_at.iter().copied())
    }

    /// Every change of the best count so far (probes that lost are not listed).
    pub fn switches(&self) -> &[Switch] {
        &self.switches
    }

    /// `updates_at` for a log line: `1: 300, 2: 28700`.
    pub fn updates_at_line(&self) -> String {
        let at: Vec<String> = self
            .updates_at()
            .map(|(threads, updates)| format!("{threads}: {updates}"))
            .collect();
        at.join(", ")
    }

    /// Takes the time of the update just run at [`Self::threads`]; returns the count for the
    /// next one when it differs.
    pub fn record(&mut self, update: Duration) -> Option<usize> {
        self.updates_at[self.current] += 1;
        let before = self.current;
        self.phase = match std::mem::replace(&mut self.phase, Phase::WarmUp { left: 0 }) {
            Phase::WarmUp { left } if left > 1 => Phase::WarmUp { left: left - 1 },
            Phase::WarmUp { .. } => self.reference(None),
            Phase::Exploit { left } if left > update => Phase::Exploit {
                left: left - update,
            },
            Phase::Exploit { .. } => self.reference(None),
            Phase::Reference {
                mut window,
                came_from,
            } => {
                window.add(update);
                if window.updates < WINDOW_UPDATES {
                    Phase::Reference { window, came_from }
                } else {
                    self.probe_neighbours(window.mean(), came_from)
                }
            }
            Phase::Probe {
                reference,
                rung,
                mut window,
                queue,
                mut timed,
            } => {
                window.add(update);
                let hopeless = window.updates >= ABORT_AFTER
                    && window.mean().as_secs_f64() > reference.as_secs_f64() * ABORT_RATIO;
                if window.updates < WINDOW_UPDATES && !hopeless {
                    Phase::Probe {
                        reference,
                        rung,
                        window,
                        queue,
                        timed,
                    }
                } else {
                    if !hopeless {
                        timed.push((rung, window.mean()));
                    }
                    self.next_probe(reference, queue, timed)
                }
            }
        };
        (self.current != before).then(|| self.threads())
    }

    /// Times the best count for a window (nothing to compare with on a one-rung ladder).
    fn reference(&mut self, came_from: Option<usize>) -> Phase {
        self.current = self.best;
        if self.ladder.len() == 1 {
            return Phase::Exploit { left: PROBE_EVERY };
        }
        Phase::Reference {
            window: Window::default(),
            came_from,
        }
    }

    /// The rungs next to the best one, except the one it was just reached from.
    fn probe_neighbours(&mut self, reference: Duration, came_from: Option<usize>) -> Phase {
        let queue: Vec<usize> = [self.best.checked_sub(1), Some(self.best + 1)]
            .into_iter()
            .flatten()
            .filter(|&r| r < self.ladder.len() && Some(r) != came_from)
            .collect();
        self.next_probe(reference, queue, Vec::new())
    }

    fn next_probe(
        &mut self,
        reference: Duration,
        mut queue: Vec<usize>,
        timed: Vec<(usize, Duration)>,
    ) -> Phase {
        if let Some(rung) = queue.pop() {
            self.current = rung;
            return Phase::Probe {
                reference,
                rung,
                window: Window::default(),
                queue,
                timed,
            };
        }
        let fastest = timed.into_iter().min_by_key(|&(_, mean)| mean);
        match fastest {
            Some((rung, mean))
                if mean.as_secs_f64() < reference.as_secs_f64() * (1.0 - SWITCH_MARGIN) =>
            {
                let came_from = self.best;
                let switch = Switch {
                    from: self.ladder[came_from],
                    to: self.ladder[rung],
                    from_mean: reference,
                    to_mean: mean,
                };
                tracing::info!(
                    threads = switch.to,
                    ms_per_update = format!("{:.2}", mean.as_secs_f64() * 1e3),
                    was = switch.from,
                    was_ms_per_update = format!("{:.2}", reference.as_secs_f64() * 1e3),
                    "threads: auto moved"
                );
                self.switches.push(switch);
                self.best = rung;
                // Climb on at once: the rung beyond may be faster still.
                self.reference(Some(came_from))
            }
            _ => {
                self.current = self.best;
                Phase::Exploit { left: PROBE_EVERY }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: Duration = Duration::from_millis(1);

    /// Runs the tuner against `cost(threads, elapsed)` for `seconds` of update time; returns
    /// the update time spent at each count.
    fn simulate(
        tuner: &mut ThreadTuner,
        seconds: f64,
        clock: &mut Duration,
        cost: impl Fn(usize, Duration) -> Duration,
    ) -> Vec<Duration> {
        let mut spent = vec![Duration::ZERO; tuner.ladder().len()];
        let end = *clock + Duration::from_secs_f64(seconds);
        while *clock < end {
            let threads = tuner.threads();
            let t = cost(threads, *clock);
            let rung = tuner.ladder().iter().position(|&n| n == threads).unwrap();
            spent[rung] += t;
            *clock += t;
            if let Some(next) = tuner.record(t) {
                assert_ne!(next, threads, "a change is only reported when there is one");
                assert_eq!(next, tuner.threads());
            }
        }
        spent
    }

    #[test]
    fn the_ladder_doubles_up_to_the_cores() {
        assert_eq!(ladder(0), [1]);
        assert_eq!(ladder(1), [1]);
        assert_eq!(ladder(2), [1, 2]);
        assert_eq!(ladder(3), [1, 2, 3]);
        assert_eq!(ladder(8), [1, 2, 4, 8]);
        assert_eq!(ladder(12), [1, 2, 4, 8, 12]);
    }

    #[test]
    fn it_moves_to_the_faster_count_and_stays_there() {
        let mut tuner = ThreadTuner::new(2);
        let mut clock = Duration::ZERO;
        let cost = |n: usize, _: Duration| if n == 2 { 6 * MS } else { 10 * MS };
        simulate(&mut tuner, 5.0, &mut clock, cost);
        assert_eq!(tuner.threads(), 2);
        assert_eq!(tuner.switches().len(), 1);
        // Steady state: only the probes of one thread, a window per round.
        let spent = simulate(&mut tuner, 600.0, &mut clock, cost);
        let share_at_one = spent[0].as_secs_f64() / 600.0;
        assert!(share_at_one < 0.02, "{share_at_one}");
        assert_eq!(tuner.switches().len(), 1, "no flapping");
        let [(1, at_one), (2, at_two)] = tuner.updates_at().collect::<Vec<_>>()[..] else {
            panic!("ladder {:?}", tuner.ladder());
        };
        assert_eq!(tuner.updates_at_line(), format!("1: {at_one}, 2: {at_two}"));
    }

    #[test]
    fn it_climbs_as_far_as_more_threads_pay() {
        // 1 -> 2 -> 4 helps, 8 is slower than 4 (the ops are too small to split further).
        let mut tuner = ThreadTuner::new(8);
        let mut clock = Duration::ZERO;
        let cost = |n: usize, _: Duration| match n {
            1 => 10 * MS,
            2 => 6 * MS,
            4 => 4 * MS,
            _ => 5 * MS,
        };
        simulate(&mut tuner, 10.0, &mut clock, cost);
        assert_eq!(tuner.threads(), 4);
        simulate(&mut tuner, 300.0, &mut clock, cost);
        assert_eq!(tuner.threads(), 4);
        let to: Vec<usize> = tuner.switches().iter().map(|s| s.to).collect();
        assert_eq!(to, [2, 4]);
    }

    #[test]
    fn it_falls_back_when_a_neighbour_takes_the_core_and_probes_cheaply_then() {
        let mut tuner = ThreadTuner::new(2);
        let mut clock = Duration::ZERO;
        let busy_from = Duration::from_secs(60);
        // Two threads collapse to 4.5x one thread's time once the other core is taken.
        let cost = |n: usize, at: Duration| match (n, at >= busy_from) {
            (1, _) => 7 * MS,
            (_, false) => 4 * MS,
            (_, true) => 31 * MS,
        };
        simulate(&mut tuner, 59.0, &mut clock, cost);
        assert_eq!(tuner.threads(), 2);
        // The next round after the neighbour arrived finds it.
        simulate(
            &mut tuner,
            PROBE_EVERY.as_secs_f64() + 2.0,
            &mut clock,
            cost,
        );
        assert_eq!(tuner.threads(), 1);
        // From then on each round tries two threads for a few updates only.
        let spent = simulate(&mut tuner, 600.0, &mut clock, cost);
        let rounds = 600.0 / PROBE_EVERY.as_secs_f64() + 1.0;
        let abandoned_probe = (31 * MS * ABORT_AFTER).as_secs_f64();
        assert!(
            spent[1].as_secs_f64() <= rounds * abandoned_probe,
            "{:?} at two threads in {rounds} rounds",
            spent[1]
        );
        assert_eq!(tuner.threads(), 1);
    }

    #[test]
    fn a_gain_under_the_margin_or_noise_does_not_move_it() {
        let mut tuner = ThreadTuner::new(2);
        let mut clock = Duration::ZERO;
        // Two threads 2 % faster, each update +-3 % at random around its mean.
        let noise = std::cell::Cell::new(0x2545_f491_4f6c_dd1d_u64);
        let cost = |n: usize, _: Duration| {
            let mut x = noise.get();
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            noise.set(x);
            let jitter = 1.0 + 0.06 * ((x % 1000) as f64 / 1000.0 - 0.5);
            let mean_ms = if n == 2 { 9.8 } else { 10.0 };
            Duration::from_secs_f64(mean_ms * jitter / 1e3)
        };
        simulate(&mut tuner, 900.0, &mut clock, cost);
        assert!(tuner.switches().is_empty(), "{:?}", tuner.switches());
        assert_eq!(tuner.threads(), 1);
    }

    #[test]
    fn one_core_leaves_nothing_to_tune() {
        let mut tuner = ThreadTuner::new(1);
        let mut clock = Duration::ZERO;
        simulate(&mut tuner, 120.0, &mut clock, |_, _| 10 * MS);
        assert_eq!(tuner.threads(), 1);
        assert!(tuner.switches().is_empty());
    }

    #[test]
    fn threads_read_as_a_count_or_auto_and_nothing_else() {
        assert_eq!("auto".parse(), Ok(Threads::Auto));
        assert_eq!("3".parse(), Ok(Threads::Fixed(3)));
        for bad in ["0", "-1", "two", "Auto", ""] {
            let e = bad.parse::<Threads>().unwrap_err().to_string();
            assert_eq!(
                e,
                format!("threads must be a count >= 1 or \"auto\", not {bad:?}")
            );
        }
        #[derive(serde::Deserialize, serde::Serialize, Debug, PartialEq)]
        struct T {
            threads: Threads,
        }
        for (text, want) in [
            ("threads = 2", Threads::Fixed(2)),
            ("threads = \"auto\"", Threads::Auto),
        ] {
            let t: T = toml::from_str(text).unwrap();
            assert_eq!(t.threads, want);
            let json = serde_json::to_string(&t).unwrap();
            assert_eq!(serde_json::from_str::<T>(&json).unwrap(), t);
        }
        assert_eq!(
            serde_json::to_string(&T {
                threads: Threads::Fixed(2)
            })
            .unwrap(),
            r#"{"threads":2}"#
        );
        let e = toml::from_str::<T>("threads = 0").unwrap_err().to_string();
        assert!(e.contains("threads must be a count >= 1"), "{e}");
        assert!(toml::from_str::<T>("threads = \"many\"").is_err());
    }
}
