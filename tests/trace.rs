//! Episode traces: recording, CSV round trip, bit-exact replay, the golden fixture, and every
//! kind of bad input giving a one-line error that names the problem (never a panic).

use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use sbppo::Error;
use sbppo::env::{
    Connectivity, EnvConfig, GroupReward, IndividualReward, Scenario, TerminalLayout,
};
use sbppo::policy::{Policy, Random, evaluate};
use sbppo::trace::{self, MAGIC, Recorder, Trace, TraceMeta};
use std::cell::RefCell;
use std::path::{Path, PathBuf};

/// The golden fixture's actions: UAV i at step t (1-based) takes (3 t + 5 i) mod 17.
struct Scripted;

impl Policy for Scripted {
    fn act(&mut self, sc: &Scenario, _: &[f32], actions: &mut [usize]) {
        let t = sc.steps() + 1;
        for (i, a) in actions.iter_mut().enumerate() {
            *a = (3 * t + 5 * i) % 17;
        }
    }
}

fn golden() -> Trace {
    trace::record_episode(&EnvConfig::default(), 7, 0, &mut Scripted, "scripted").unwrap()
}

fn golden_csv() -> String {
    golden().to_csv().unwrap()
}

fn fixture_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/golden_trace.csv")
}

fn tmp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sbppo-trace-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The error's Display, checked to be a single line.
fn one_line(e: &Error) -> String {
    let s = e.to_string();
    assert!(
        !s.contains('\n') && !s.contains('\r'),
        "multi-line error: {s:?}"
    );
    s
}

fn parse_err(text: &str) -> String {
    match Trace::from_csv(text.as_bytes()) {
        Ok(_) => panic!("accepted invalid trace"),
        Err(e) => {
            assert!(matches!(e, Error::Trace(_)), "not a trace error: {e:?}");
            one_line(&e)
        }
    }
}

/// Applies `f` to every line (with its 1-based number); `None` drops the line.
fn edit(text: &str, f: impl Fn(usize, &str) -> Option<String>) -> String {
    let mut out = String::new();
    for (k, l) in text.lines().enumerate() {
        if let Some(l) = f(k + 1, l) {
            out.push_str(&l);
            out.push('\n');
        }
    }
    out
}

/// Replaces field `col` of the row starting with `prefix`.
fn set_field(text: &str, prefix: &str, col: usize, value: impl Fn(&str) -> String) -> String {
    assert!(
        text.lines().any(|l| l.starts_with(prefix)),
        "no row {prefix}"
    );
    edit(text, |_, l| {
        if l.starts_with(prefix) {
            let mut f: Vec<String> = l.split(',').map(String::from).collect();
            f[col] = value(&f[col]);
            Some(f.join(","))
        } else {
            Some(l.to_string())
        }
    })
}

fn line_of(text: &str, prefix: &str) -> usize {
    text.lines()
        .position(|l| l.starts_with(prefix))
        .expect("row present")
        + 1
}

#[test]
fn random_policy_trace_round_trips_and_replays() {
    let cfg = EnvConfig::default();
    let recorder: RefCell<Option<Recorder>> = RefCell::new(None);
    let meta = TraceMeta {
        policy: "random".into(),
        seed: 11,
        scenario: 0,
        episode: 1,
    };
    let metrics = evaluate(
        &cfg,
        11,
        2,
        &mut Random::new(11),
        |ep, sc| {
            if ep == 1 {
                *recorder.borrow_mut() = Some(Recorder::new(sc, meta.clone()));
            }
        },
        // Steps of episode 0 reach no recorder; those of episode 1 reach it (and it would
        // ignore views of other episodes anyway).
        |view| {
            if let Some(r) = recorder.borrow_mut().as_mut() {
                r.record(&view);
            }
        },
    )
    .unwrap();
    let trace = recorder.into_inner().unwrap().finish();
    assert_eq!(trace.steps.len(), 100);
    assert_eq!(trace.meta, meta);
    let path = tmp("random.csv");
    trace.write_csv(&path).unwrap();
    let back = Trace::read_csv(&path).unwrap();
    assert_eq!(back, trace);
    // Bit-exact: writing it again gives the same bytes.
    assert_eq!(
        back.to_csv().unwrap().as_bytes(),
        std::fs::read(&path).unwrap().as_slice()
    );
    let report = back.replay().unwrap();
    assert_eq!(report.steps, 100);
    // Start: 2 per terminal and 4 per UAV; per step: the observation digest, 11 per UAV
    // (state, reward, energy, undone, three reward terms, component), 4.
    assert_eq!(report.values, 2 * 120 + 4 * 10 + 100 * (1 + 10 * 11 + 4));
    assert_eq!(report.metrics, metrics[1]);
    assert!(!report.to_string().contains('\n'));
    // The convenience function records the same episode.
    let again = trace::record_episode(&cfg, 11, 1, &mut Random::new(11), "random").unwrap();
    assert_eq!(again, trace);
}

#[test]
fn recorder_ignores_other_episodes() {
    let cfg = EnvConfig {
        episode_length: 5,
        ..EnvConfig::default()
    };
    let recorder: RefCell<Option<Recorder>> = RefCell::new(None);
    evaluate(
        &cfg,
        3,
        3,
        &mut Random::new(3),
        |ep, sc| {
            if ep == 0 {
                *recorder.borrow_mut() = Some(Recorder::new(
                    sc,
                    TraceMeta {
                        seed: 3,
                        episode: 0,
                        ..TraceMeta::default()
                    },
                ));
            }
        },
        |view| recorder.borrow_mut().as_mut().unwrap().record(&view),
    )
    .unwrap();
    let r = recorder.into_inner().unwrap();
    assert_eq!(r.steps(), 5);
    r.finish().replay().unwrap();
}

#[test]
fn every_config_variant_round_trips_and_replays() {
    let base = EnvConfig {
        n_uavs: 6,
        n_terminals: 50,
        episode_length: 30,
        uav_slots: Some(4),
        sensed_terminals: 7,
        ..EnvConfig::default()
    };
    let configs = [
        EnvConfig {
            terminal_layout: TerminalLayout::Clustered {
                clusters: 4,
                sigma: 0.07,
                separation: 0.3,
            },
            connectivity: Connectivity::Shield { undo_penalty: 0.25 },
            individual_reward: IndividualReward::Exclusive,
            group_reward: GroupReward::ComponentAverage,
            ..base.clone()
        },
        EnvConfig {
            connectivity: Connectivity::None,
            drag: 0.7,
            v_max: 1.5,
            ..base.clone()
        },
        EnvConfig {
            connectivity: Connectivity::Penalty { weight: 0.1 + 0.2 },
            dt: 0.5,
            uav_slots: None,
            ..base
        },
    ];
    let name = "ckpt:/tmp/a,b#c=d\n\\x\t\u{1}é";
    for (k, cfg) in configs.iter().enumerate() {
        let t = trace::record_episode(cfg, 40 + k as u64, 0, &mut Random::new(5), name).unwrap();
        let csv = t.to_csv().unwrap();
        assert!(csv.contains("# env.connectivity="));
        let back = Trace::from_csv(csv.as_bytes()).unwrap();
        assert_eq!(back.config, *cfg);
        assert_eq!(back.meta.policy, name);
        assert_eq!(back, t);
        back.replay().unwrap();
    }
}

#[test]
fn golden_trace_matches_fixture_and_replays() {
    let csv = golden_csv();
    let path = fixture_path();
    if std::env::var("SBPPO_BLESS").is_ok_and(|v| v == "1") {
        sbppo::fsutil::write_atomic(&path, csv.as_bytes()).unwrap();
    }
    let fixture = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; regenerate it with SBPPO_BLESS=1", path.display()));
    if fixture != csv {
        let (k, (a, b)) = fixture
            .lines()
            .zip(csv.lines())
            .enumerate()
            .find(|(_, (a, b))| a != b)
            .unwrap_or((0, ("(length differs)", "")));
        panic!(
            "golden trace differs from {} at line {}:\n  fixture:  {a}\n  computed: {b}\n\
             (if the change is intended, rerun with SBPPO_BLESS=1)",
            path.display(),
            k + 1
        );
    }
    assert!(fixture.starts_with(MAGIC));
    assert!(
        fixture.len() < 200_000,
        "fixture is {} bytes",
        fixture.len()
    );
    let t = Trace::read_csv(&path).unwrap();
    assert_eq!(t, golden());
    assert_eq!(
        t.meta,
        TraceMeta {
            policy: "scripted".into(),
            seed: 7,
            scenario: 0,
            episode: 0
        }
    );
    assert_eq!(t.steps[0].actions, vec![3, 8, 13, 1, 6, 11, 16, 4, 9, 14]);
    let report = t.replay().unwrap();
    assert_eq!(report.steps, 100);
    assert_eq!(report.values, 2 * 120 + 4 * 10 + 100 * (1 + 10 * 11 + 4));
}

#[test]
fn missing_file_is_an_io_error() {
    let e = Trace::read_csv(Path::new("/nonexistent/sbppo/trace.csv")).unwrap_err();
    assert!(matches!(e, Error::Io(_)), "{e:?}");
    assert!(one_line(&e).contains("/nonexistent/sbppo/trace.csv"));
}

#[test]
fn empty_and_foreign_files_are_named() {
    let path = tmp("empty.csv");
    std::fs::write(&path, "").unwrap();
    let e = one_line(&Trace::read_csv(&path).unwrap_err());
    assert!(e.contains("empty file") && e.contains("empty.csv"), "{e}");
    assert!(parse_err("\n \n").contains("empty file"));
    assert!(parse_err("kind,step\nuav,1\n").contains("not an sbppo trace"));
    assert!(parse_err("# sbppo-trace v1\n").contains("unsupported trace version \"v1\""));
    assert!(parse_err(&format!("{MAGIC}\n")).contains("truncated file"));
}

#[test]
fn garbage_bytes_are_rejected_in_one_line() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for len in [1, 7, 100, 5000] {
        let bytes: Vec<u8> = (0..len).map(|_| rng.random::<u8>()).collect();
        let e = Trace::from_csv(&bytes).unwrap_err();
        one_line(&e);
    }
    // Garbage behind a valid magic line, including invalid UTF-8.
    let mut bytes = format!("{MAGIC}\n# env.map_size=200\n").into_bytes();
    bytes.extend([0xff, 0xfe, b'\n', 0x00, b'\n']);
    let e = one_line(&Trace::from_csv(&bytes).unwrap_err());
    assert!(e.contains("line 3: not valid UTF-8"), "{e}");
}

#[test]
fn truncated_files_say_where_they_end() {
    let csv = golden_csv();
    // At a line boundary, right after step 60.
    let end = line_of(&csv, "step,61,");
    let cut: String = csv
        .lines()
        .take(end - 1)
        .map(|l| format!("{l}\n"))
        .collect();
    let path = tmp("cut-boundary.csv");
    std::fs::write(&path, &cut).unwrap();
    let e = one_line(&Trace::read_csv(&path).unwrap_err());
    assert!(
        e.contains("truncated file") && e.contains("ends after step 60 of 100"),
        "{e}"
    );
    // At a line boundary inside step 61 (its step row and 4 uav rows present).
    let cut: String = csv
        .lines()
        .take(end + 4)
        .map(|l| format!("{l}\n"))
        .collect();
    let e = parse_err(&cut);
    assert!(
        e.contains("ends in step 61 of 100 (4 of 10 uav rows present)"),
        "{e}"
    );
    // In the middle of a line of step 50.
    let at = csv.find("uav,50,3,").unwrap() + 12;
    let e = parse_err(&csv[..at]);
    let line = line_of(&csv, "uav,50,3,");
    assert!(
        e.contains("truncated file") && e.contains("step 50 of 100"),
        "{e}"
    );
    assert!(e.contains(&format!("line {line} is cut off")), "{e}");
    // In the header, and inside the terminal rows.
    let e = parse_err(&csv[..csv.find("# env.drag").unwrap() + 5]);
    assert!(e.contains("truncated file") && e.contains("header"), "{e}");
    let e = parse_err(&csv[..csv.find("terminal,0,10,").unwrap()]);
    assert!(
        e.contains("ends in the terminal rows (10 of 120 present)"),
        "{e}"
    );
    // Every cut point is an error (or, at the very end, the whole trace).
    for at in (0..csv.len()).step_by(997) {
        one_line(&Trace::from_csv(&csv.as_bytes()[..at]).unwrap_err());
    }
}

#[test]
fn an_edited_value_is_found_by_the_replay_at_its_step() {
    let csv = golden_csv();
    let edited = set_field(&csv, "uav,37,3,", 4, |x| {
        let x: f64 = x.parse().unwrap();
        (if x > 100.0 { x - 0.5 } else { x + 0.5 }).to_string()
    });
    let t = Trace::from_csv(edited.as_bytes()).unwrap();
    match t.replay() {
        Err(e @ Error::ReplayMismatch { step: 37, .. }) => {
            let s = one_line(&e);
            assert!(
                s.contains("step 37") && s.contains("uav 3 x: recorded"),
                "{s}"
            );
        }
        other => panic!("expected a mismatch at step 37, got {other:?}"),
    }
    // The smallest possible edit: one bit of a reward.
    let edited = set_field(&csv, "uav,80,9,", 8, |r| {
        let r: f64 = r.parse().unwrap();
        f64::from_bits(r.to_bits() ^ 1).to_string()
    });
    let e = Trace::from_csv(edited.as_bytes())
        .unwrap()
        .replay()
        .unwrap_err();
    assert!(matches!(e, Error::ReplayMismatch { step: 80, .. }), "{e:?}");
    assert!(one_line(&e).contains("uav 9 reward"));
    // A step row value.
    let edited = set_field(&csv, "step,12,", 12, |c| {
        if c == "1" { "0".into() } else { "1".into() }
    });
    let e = Trace::from_csv(edited.as_bytes())
        .unwrap()
        .replay()
        .unwrap_err();
    assert!(
        one_line(&e).contains("replay differs at step 12: connected"),
        "{e}"
    );
}

#[test]
fn edited_actions_are_caught() {
    let csv = golden_csv();
    // Step 20, UAV 4 took (60 + 20) % 17 = 12 (high, NW); make it 4 (low, NW).
    let edited = set_field(&csv, "uav,20,4,", 3, |a| {
        assert_eq!(a, "12");
        "4".into()
    });
    let e = Trace::from_csv(edited.as_bytes())
        .unwrap()
        .replay()
        .unwrap_err();
    assert!(matches!(e, Error::ReplayMismatch { step: 20, .. }), "{e:?}");
    assert!(one_line(&e).contains("uav 4"));
    for bad in ["17", "-1", "1.5", ""] {
        let edited = set_field(&csv, "uav,20,4,", 3, |_| bad.into());
        let e = parse_err(&edited);
        let line = line_of(&csv, "uav,20,4,");
        assert!(
            e.contains(&format!("line {line}")) && e.contains("action"),
            "{e}"
        );
    }
}

#[test]
fn edited_config_lines_are_caught() {
    let csv = golden_csv();
    let replace = |from: &str, to: &str| {
        assert!(csv.contains(from), "{from}");
        csv.replacen(from, to, 1)
    };
    let e = parse_err(&replace("# env.comm_range=30\n", "# env.comm_range=-3\n"));
    let line = line_of(&csv, "# env.comm_range=");
    assert!(
        e.contains(&format!("line {line}: invalid config: env.comm_range")),
        "{e}"
    );
    assert!(e.contains("-3"), "{e}");
    let e = parse_err(&replace(
        "# env.comm_range=30\n",
        "# env.comm_range=thirty\n",
    ));
    assert!(
        e.contains("env.comm_range") && e.contains("not a finite number"),
        "{e}"
    );
    let e = parse_err(&replace(
        "# env.connectivity=penalty\n",
        "# env.connectivity=magic\n",
    ));
    assert!(
        e.contains("env.connectivity") && e.contains("valid: penalty, shield, none, repair"),
        "{e}"
    );
    let e = parse_err(&replace(
        "# env.connectivity=penalty\n",
        "# env.connectivity=none\n",
    ));
    assert!(
        e.contains("env.connectivity.weight") && e.contains("does not apply"),
        "{e}"
    );
    let e = parse_err(&replace("# env.drag=0.8\n", ""));
    assert!(e.contains("lacks the key `env.drag`"), "{e}");
    let e = parse_err(&replace(
        "# env.drag=0.8\n",
        "# env.drag=0.8\n# env.drag=0.8\n",
    ));
    assert!(e.contains("duplicate header key `env.drag`"), "{e}");
    let e = parse_err(&replace("# env.drag=0.8\n", "# env.dragg=0.8\n"));
    assert!(e.contains("unknown header key \"env.dragg\""), "{e}");
    let e = parse_err(&replace("# meta.seed=7\n", "# meta.seed=seven\n"));
    assert!(e.contains("meta.seed"), "{e}");
    // A valid but different config parses, and the replay names the first changed value:
    // UAV 0 accelerates north at low thrust at step 1.
    let t = Trace::from_csv(replace("# env.accel_low=0.5\n", "# env.accel_low=0.6\n").as_bytes());
    let e = t.unwrap().replay().unwrap_err();
    assert!(matches!(e, Error::ReplayMismatch { step: 1, .. }), "{e:?}");
    assert!(one_line(&e).contains("uav 0 y"), "{e}");
}

#[test]
fn bad_rows_are_named_with_their_line() {
    let csv = golden_csv();
    let line = line_of(&csv, "uav,5,2,");
    let e = parse_err(&set_field(&csv, "uav,5,2,", 4, |_| "250".into()));
    assert!(
        e.contains(&format!("line {line}")) && e.contains("off the map [0, 200]"),
        "{e}"
    );
    let e = parse_err(&set_field(&csv, "uav,5,2,", 4, |_| "-0.5".into()));
    assert!(e.contains("off the map"), "{e}");
    let e = parse_err(&set_field(&csv, "uav,5,2,", 8, |_| "NaN".into()));
    assert!(
        e.contains(&format!("line {line}")) && e.contains("`reward` NaN is not finite"),
        "{e}"
    );
    let e = parse_err(&set_field(&csv, "uav,5,2,", 7, |_| "inf".into()));
    assert!(e.contains("not finite"), "{e}");
    let e = parse_err(&set_field(&csv, "uav,5,2,", 6, |_| "1.2.3".into()));
    assert!(e.contains("`vx` \"1.2.3\" is not a number"), "{e}");
    let e = parse_err(&set_field(&csv, "terminal,0,3,", 5, |_| "1e9".into()));
    assert!(e.contains("terminal 3") && e.contains("off the map"), "{e}");
    let e = parse_err(&set_field(&csv, "step,9,", 10, |_| "1.5".into()));
    assert!(e.contains("coverage 1.5 is not in [0, 1]"), "{e}");
    let e = parse_err(&edit(&csv, |k, l| {
        Some(if k == line {
            "uav,5,2,1".into()
        } else {
            l.into()
        })
    }));
    assert!(e.contains(&format!("line {line}: 4 fields")), "{e}");
    let e = parse_err(&edit(&csv, |k, l| {
        Some(if k == line {
            l.replacen("uav", "ufo", 1)
        } else {
            l.into()
        })
    }));
    assert!(e.contains("unknown row kind \"ufo\""), "{e}");
    let e = parse_err(&set_field(&csv, "uav,5,2,", 1, |_| "101".into()));
    assert!(
        e.contains("step 101 is beyond the episode length 100"),
        "{e}"
    );
    let e = parse_err(&set_field(&csv, "uav,5,2,", 2, |_| "10".into()));
    assert!(e.contains("uav id 10 is not in 0..10"), "{e}");
    let e = parse_err(&csv.replacen("kind,step,id", "kind,stpe,id", 1));
    assert!(e.contains("expected the column header"), "{e}");
}

#[test]
fn missing_and_duplicate_rows_are_named() {
    let csv = golden_csv();
    let line = line_of(&csv, "uav,42,7,");
    let e = parse_err(&edit(&csv, |k, l| (k != line).then(|| l.to_string())));
    assert!(
        e.contains("missing row: the uav row of uav 7 at step 42"),
        "{e}"
    );
    let step_line = line_of(&csv, "step,42,");
    let e = parse_err(&edit(&csv, |k, l| (k != step_line).then(|| l.to_string())));
    assert!(e.contains("missing row: the step row of step 42"), "{e}");
    let dup = edit(&csv, |k, l| {
        Some(if k == line {
            format!("{l}\n{l}")
        } else {
            l.into()
        })
    });
    let e = parse_err(&dup);
    assert!(
        e.contains("duplicate row: the uav row of uav 7 at step 42"),
        "{e}"
    );
    assert!(
        e.contains(&format!("line {}", line + 1)) && e.contains(&format!("line {line}")),
        "{e}"
    );
    // Rows in another order (e.g. sorted in a spreadsheet) are fine; CRLF line ends too.
    let mut lines: Vec<&str> = csv.lines().collect();
    let header = lines.iter().position(|l| l.starts_with("kind,")).unwrap() + 1;
    lines[header..].reverse();
    let shuffled = lines.join("\r\n") + "\r\n";
    assert_eq!(Trace::from_csv(shuffled.as_bytes()).unwrap(), golden());
}

#[test]
fn invalid_in_memory_traces_are_not_written() {
    let mut t = golden();
    t.steps.pop();
    let e = one_line(&t.write_csv(&tmp("partial.csv")).unwrap_err());
    assert!(e.contains("99 steps recorded, the episode has 100"), "{e}");
    let mut t = golden();
    t.steps[3].actions[1] = 99;
    assert!(one_line(&t.replay().unwrap_err()).contains("step 4: action 99 of uav 1"));
    let mut t = golden();
    t.steps[3].positions[1][0] = f64::NAN;
    assert!(one_line(&t.to_csv().unwrap_err()).contains("off the map"));
}

#[test]
fn random_edits_never_panic() {
    let csv = golden_csv().into_bytes();
    let mut rng = ChaCha8Rng::seed_from_u64(99);
    let (mut parsed, mut replayed) = (0, 0);
    for round in 0..400 {
        let mut b = csv.clone();
        match round % 4 {
            0 => {
                for _ in 0..rng.random_range(1..4) {
                    let at = rng.random_range(0..b.len());
                    b[at] = rng.random::<u8>();
                }
            }
            1 => {
                let at = rng.random_range(0..b.len());
                b[at] ^= 1 << rng.random_range(0..8);
            }
            2 => b.truncate(rng.random_range(0..b.len())),
            _ => {
                // Replace a digit by another digit: most such edits still parse.
                let digits: Vec<usize> = (0..b.len()).filter(|&k| b[k].is_ascii_digit()).collect();
                let at = digits[rng.random_range(0..digits.len())];
                b[at] = b'0' + rng.random_range(0..10u8);
            }
        }
        match Trace::from_csv(&b) {
            Err(e) => {
                one_line(&e);
            }
            Ok(t) => {
                parsed += 1;
                match t.replay() {
                    Ok(_) => replayed += 1,
                    Err(e) => {
                        one_line(&e);
                    }
                }
            }
        }
    }
    assert!(parsed > 10, "only {parsed} mutated traces parsed");
    assert!(
        replayed > 0,
        "no mutated trace replayed (identical digit edits should)"
    );
    let _ = rng.next_u32();
}

/// Format 3 explains every reward: in every uav row `reward = (individual + group) / energy +
/// link` bit for bit, the undone flags add up to the step's interventions and carry the undo
/// penalty, and the components say whether the swarm is connected. Checked on shield episodes
/// (with an undo penalty) and on penalty episodes, each with its own link term.
#[test]
fn every_reward_is_explained_by_its_terms() {
    let shield = EnvConfig {
        connectivity: Connectivity::Shield { undo_penalty: 0.25 },
        individual_reward: IndividualReward::Exclusive,
        group_reward: GroupReward::ComponentAverage,
        ..EnvConfig::default()
    };
    let penalty = EnvConfig::default();
    for (cfg, name) in [(shield, "shield"), (penalty, "penalty")] {
        let t = trace::record_episode(&cfg, 3, 0, &mut Random::new(3), "random").unwrap();
        let (mut undone, mut outside) = (0, 0);
        for (k, s) in t.steps.iter().enumerate() {
            for i in 0..cfg.n_uavs {
                let r = s.terms[i];
                let want = (r.individual + r.group) / s.energy[i] + r.link;
                assert_eq!(
                    want.to_bits(),
                    s.rewards[i].to_bits(),
                    "{name} step {} uav {i}",
                    k + 1
                );
                match cfg.connectivity {
                    Connectivity::Shield { undo_penalty } => {
                        let l = if s.undone[i] { -undo_penalty } else { 0.0 };
                        assert_eq!(r.link, l);
                    }
                    _ => {
                        assert!(!s.undone[i]);
                        outside += usize::from(r.link == -5.0);
                    }
                }
            }
            let n_undone = s.undone.iter().filter(|&&u| u).count();
            assert_eq!(n_undone, s.interventions);
            undone += n_undone;
            assert_eq!(s.connected, s.components.iter().all(|&c| c == 0));
        }
        // Both kinds of episode exercise their term.
        assert!(
            undone + outside > 0,
            "{name}: no connectivity term in the episode"
        );
        // Read back from CSV, the terms are the same bits.
        let back = Trace::from_csv(t.to_csv().unwrap().as_bytes()).unwrap();
        assert_eq!(back, t);
    }
}

/// A version-2 file (before the per-UAV reward terms) is refused in one line naming both
/// versions.
#[test]
fn a_version_2_trace_is_refused_in_one_line() {
    let csv = golden_csv().replacen("# sbppo-trace v3", "# sbppo-trace v2", 1);
    let e = Trace::from_csv(csv.as_bytes()).unwrap_err().to_string();
    assert!(
        e.contains("unsupported trace version \"v2\"")
            && e.contains("reads v3")
            && !e.contains('\n'),
        "{e}"
    );
}
