//! Throughput measurements shared by `sbppo bench` and the criterion benches. Speed is measured
//! here, never asserted in tests.

pub mod nn;

use crate::env::{DENSE_MAX_UAVS, EnvConfig, N_ACTIONS, Neighbors, Scenario, VecEnv};
use crate::error::Result;
use crate::nn::{Arch, Model};
use crate::ppo::{TrainConfig, Trainer};
use std::time::Instant;

/// The paper-size scenario, and scaled ones that keep its terminal and UAV density.
pub fn env_sizes() -> Vec<(String, EnvConfig)> {
    let scaled = |n: usize| {
        let factor = (n as f64 / 10.0).sqrt();
        EnvConfig {
            n_uavs: n,
            n_terminals: 12 * n,
            map_size: 200.0 * factor,
            scenarios: 1,
            // The paper's n - 1 neighbour slots make the observation O(n) per agent; ten
            // thousand slots of which at most a handful are filled would only measure memset.
            uav_slots: Some(9),
            ..EnvConfig::default()
        }
    };
    vec![
        (
            "paper (10 UAVs, 120 terminals, 5 scenarios)".into(),
            EnvConfig::default(),
        ),
        ("100 UAVs, 1200 terminals".into(), scaled(100)),
        ("1000 UAVs, 12000 terminals".into(), scaled(1000)),
    ]
}

/// A fixed table of pseudo-random actions for `agents` agents and 97 steps, so that a loop
/// measures the environment alone, without a policy.
fn action_table(agents: usize) -> Vec<usize> {
    (0..agents * 97)
        .map(|k| (k * 7919 + k / 13) % N_ACTIONS)
        .collect()
}

/// Calls `step(k)` for k = 0, 1, ... until at least `seconds` have passed; each call
/// advances `agents` agents by one step. Returns agent-steps per second.
fn agent_steps_per_second(
    seconds: f64,
    agents: usize,
    mut step: impl FnMut(usize) -> Result<()>,
) -> Result<f64> {
    let (start, mut k) = (Instant::now(), 0usize);
    loop {
        for _ in 0..10 {
            step(k)?;
            k += 1;
        }
        let t = start.elapsed().as_secs_f64();
        if t >= seconds {
            return Ok((k * agents) as f64 / t);
        }
    }
}

/// Agent-steps per second of `cfg` over at least `seconds`: step, observations, adjacency and
/// rewards of every scenario, with scripted pseudo-random actions (no policy cost), episodes
/// reset as they end (resets included in the time).
pub fn env_agent_steps_per_second(cfg: &EnvConfig, seconds: f64) -> Result<f64> {
    let mut env = VecEnv::new(cfg.clone(), 0)?;
    let mut buf = env.buffers();
    let agents = cfg.n_uavs * cfg.scenarios;
    let table = action_table(agents);
    env.reset(None, &mut buf)?;
    agent_steps_per_second(seconds, agents, |k| {
        if buf.truncated {
            env.reset(None, &mut buf)?;
        }
        let at = (k % 97) * agents;
        env.step(&table[at..at + agents], &mut buf)
    })
}

/// Agent-steps per second of `cfg` when every episode starts from a deployed swarm: UAVs on a
/// square lattice of spacing 24 (each linked to its 4 lattice neighbours, about the paper's degree)
/// in the middle of the map, instead of docs/scenario.md §1.1's placement, which packs a large
/// swarm into a blob where every UAV has hundreds of neighbours. It isolates how the per-agent cost
/// scales with the swarm size at a fixed neighbourhood size.
pub fn env_lattice_agent_steps_per_second(cfg: &EnvConfig, seconds: f64) -> Result<f64> {
    let n = cfg.n_uavs;
    let side = (n as f64).sqrt().ceil() as usize;
    let origin = (cfg.map_size - 24.0 * (side - 1) as f64) / 2.0;
    let lattice: Vec<[f64; 2]> = (0..n)
        .map(|k| {
            [
                origin + 24.0 * (k % side) as f64,
                origin + 24.0 * (k / side) as f64,
            ]
        })
        .collect();
    let mut sc = Scenario::seeded(cfg.clone(), 0)?;
    sc.reset()?;
    let terminals = sc.terminals().to_vec();
    let rest = vec![[0.0; 2]; n];
    let table = action_table(n);
    let mut obs = vec![0.0f32; n * cfg.obs_dim()];
    // The adjacency as VecEnv writes it: dense up to DENSE_MAX_UAVS, neighbour lists above.
    let dense = n <= DENSE_MAX_UAVS;
    let mut adj = vec![0.0f32; if dense { n * n } else { 0 }];
    let (mut lists, mut rewards) = (Neighbors::default(), vec![0.0f64; n]);
    sc.reset_to(&terminals, &lattice, &rest)?;
    agent_steps_per_second(seconds, n, |k| {
        if sc.steps() == cfg.episode_length {
            sc.reset_to(&terminals, &lattice, &rest)?;
        }
        let at = (k % 97) * n;
        sc.step(&table[at..at + n], &mut rewards)?;
        sc.write_observations(&mut obs);
        if dense {
            sc.graph().write_adjacency(&mut adj);
        } else {
            lists.clear();
            sc.graph().append_lists(&mut lists);
        }
        Ok(())
    })
}

/// Mean number of linked UAVs per UAV at the start of an episode of `cfg` (docs/scenario.md §1.1
/// placement).
pub fn mean_start_degree(cfg: &EnvConfig) -> Result<f64> {
    let mut sc = Scenario::seeded(cfg.clone(), 0)?;
    sc.reset()?;
    let links: usize = (0..cfg.n_uavs).map(|i| sc.graph().neighbors(i).len()).sum();
    Ok(links as f64 / cfg.n_uavs as f64)
}

/// The `sbppo bench env` report: one line per measurement, handed to `out` as soon as it is
/// measured.
pub fn env_report(seconds: f64, out: &mut dyn FnMut(String)) -> Result<()> {
    let mut paper = (0.0, None);
    let cpu = |c: Option<f64>, base: Option<f64>| {
        c.map_or(String::new(), |c| {
            let ratio = base.map_or(String::new(), |b| format!(", {:.2}x paper", c / b));
            format!("; CPU {c:.0} ns per agent-step{ratio}")
        })
    };
    for (k, (name, cfg)) in env_sizes().into_iter().enumerate() {
        let (ns, cpu_ns) = ns_per_agent_step(|| env_agent_steps_per_second(&cfg, seconds))?;
        if k == 0 {
            paper = (ns, cpu_ns);
        }
        let degree = mean_start_degree(&cfg)?;
        out(format!(
            "{name}: {:.3} M agent-steps/s, {ns:.0} ns per agent-step ({:.1}x paper){}, mean start degree {degree:.1}",
            1e3 / ns,
            ns / paper.0,
            cpu(cpu_ns, paper.1),
        ));
        if cfg.n_uavs > 10 {
            let (ns, cpu_ns) =
                ns_per_agent_step(|| env_lattice_agent_steps_per_second(&cfg, seconds))?;
            out(format!(
                "{name}, lattice start (degree 4): {:.3} M agent-steps/s, {ns:.0} ns per agent-step ({:.1}x paper){}",
                1e3 / ns,
                ns / paper.0,
                cpu(cpu_ns, paper.1),
            ));
        }
    }
    Ok(())
}

/// Matmul FLOPs of one training iteration of `cfg` (2 m n k per product, [`Model::matmul_flops`]):
/// the rollout's forwards (every step of every scenario, plus the bootstrap forward) and
/// `epochs` forward + backward passes over every sample, with the routing's reach.
pub fn iteration_flops(model: &Model, cfg: &TrainConfig) -> u64 {
    let (e, p) = (&cfg.env, &cfg.ppo);
    let reach = cfg.routing.reach();
    let (rollout, _) = model.matmul_flops(e.scenarios * (e.episode_length + 1), reach);
    let (f, b) = model.matmul_flops(e.scenarios * e.episode_length, reach);
    rollout + p.epochs as u64 * (f + b)
}

/// Wall-clock and CPU nanoseconds per agent-step of a measurement returning agent-steps per
/// second (CPU: the same steps over the process's CPU time, `None` without /proc).
fn ns_per_agent_step(measure: impl FnOnce() -> Result<f64>) -> Result<(f64, Option<f64>)> {
    let (cpu0, t0) = (process_cpu_seconds(), Instant::now());
    let rate = measure()?;
    let wall = t0.elapsed().as_secs_f64();
    let cpu = cpu0
        .zip(process_cpu_seconds())
        .map(|(a, b)| 1e9 / rate * (b - a) / wall);
    Ok((1e9 / rate, cpu))
}

/// Seconds of CPU time this process has used, all threads (utime + stime of /proc/self/stat, in
/// Linux's 100 ticks per second); `None` where that file is missing. CPU time, unlike wall
/// time, does not count the time other processes on a shared machine take.
pub fn process_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    // Fields after the parenthesised command name (which may hold spaces): state is field 3,
    // utime and stime fields 14 and 15.
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// The peak resident set size of this process so far in bytes (VmHWM of /proc/self/status);
/// `None` where that file is missing.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// One size of the `sbppo bench scale` report.
#[derive(Debug, Clone, Copy)]
pub struct ScalePoint {
    /// UAVs.
    pub n_uavs: usize,
    /// Environment: wall-clock nanoseconds per agent-step.
    pub env_ns: f64,
    /// Environment: CPU nanoseconds per agent-step (`None` without /proc).
    pub env_cpu_ns: Option<f64>,
    /// A full `gcn-shared` iteration: wall-clock seconds per 1,000 agent-samples.
    pub train_s: f64,
    /// The same in CPU seconds (all threads; `None` without /proc).
    pub train_cpu_s: Option<f64>,
    /// Iterations measured.
    pub iterations: usize,
    /// Peak resident set size of the process after this size (bytes; `None` without /proc).
    pub peak_rss: Option<u64>,
}

/// Measures `sbppo bench scale` at `n` UAVs: the environment of [`EnvConfig::scaled`] for at
/// least `seconds`, then full `gcn-shared` iterations (rollout and update, paper PPO settings)
/// until at least `seconds` have passed and at least two were timed (one alone is noisy at
/// 1,000 UAVs), after one warm-up iteration.
pub fn scale_point(n: usize, seconds: f64, threads: usize) -> Result<ScalePoint> {
    let env = EnvConfig::scaled(n);
    let (env_ns, env_cpu_ns) = ns_per_agent_step(|| env_agent_steps_per_second(&env, seconds))?;
    let mut t = Trainer::new(TrainConfig {
        env,
        ..TrainConfig::default()
    })?;
    t.set_threads(threads);
    t.iterate()?;
    let cpu0 = process_cpu_seconds();
    let (start, mut k) = (Instant::now(), 0usize);
    while k < 2 || start.elapsed().as_secs_f64() < seconds {
        t.iterate()?;
        k += 1;
    }
    let wall = start.elapsed().as_secs_f64();
    let cpu = cpu0.zip(process_cpu_seconds()).map(|(a, b)| b - a);
    let c = &t.config().env;
    let thousands = (k * c.episode_length * c.scenarios * c.n_uavs) as f64 / 1000.0;
    Ok(ScalePoint {
        n_uavs: n,
        env_ns,
        env_cpu_ns,
        train_s: wall / thousands,
        train_cpu_s: cpu.map(|c| c / thousands),
        iterations: k,
        peak_rss: peak_rss_bytes(),
    })
}

/// The `sbppo bench scale` report: [`scale_point`] at 10, 100 and 1,000 UAVs (the paper's
/// scenario and [`EnvConfig::scaled`]), one line each as soon as it is measured, with the ratios
/// to the paper's size.
pub fn scale_report(
    sizes: &[usize],
    seconds: f64,
    threads: usize,
    out: &mut dyn FnMut(String),
) -> Result<()> {
    let mut paper: Option<ScalePoint> = None;
    let opt = |v: Option<f64>, f: &dyn Fn(f64) -> String| v.map_or("n/a".to_string(), f);
    for &n in sizes {
        let p = scale_point(n, seconds, threads)?;
        let base = *paper.get_or_insert(p);
        let ratio = |a: Option<f64>, b: Option<f64>| a.zip(b).map(|(a, b)| a / b);
        out(format!(
            "{n} UAVs: env {:.0} ns per agent-step ({} CPU, {}x paper); gcn-shared iteration {:.3} s per 1,000 agent-samples ({} CPU, {}x paper, {} iterations, {threads} threads); peak RSS {}",
            p.env_ns,
            opt(p.env_cpu_ns, &|v| format!("{v:.0} ns")),
            opt(ratio(p.env_cpu_ns, base.env_cpu_ns), &|v| format!("{v:.2}")),
            p.train_s,
            opt(p.train_cpu_s, &|v| format!("{v:.3} s")),
            opt(ratio(p.train_cpu_s, base.train_cpu_s), &|v| format!(
                "{v:.2}"
            )),
            p.iterations,
            p.peak_rss.map_or("n/a".to_string(), |b| format!(
                "{:.0} MiB",
                b as f64 / (1 << 20) as f64
            )),
        ));
    }
    Ok(())
}

/// The `sbppo bench train` report: for every architecture at paper size, seconds per
/// iteration (one episode in each of 5 scenarios, then 10 epochs x 4 minibatches) split into
/// rollout and update, and agent-samples per second; each phase's share (rollout, advantages,
/// gathers, forward, losses, backward, the chunks' reduction, clipping and Adam); and the ratio
/// of the iteration to its FLOP floor: its matmul FLOPs ([`iteration_flops`]) at faer's
/// large-matmul rate (the fastest of one 1024^3 product timed before every iteration, so that
/// both see the same load), times `min(threads, cores)`, for the fastest iteration and the mean
/// one. Each architecture
/// is measured for at least `seconds` after one warm-up iteration, on `threads` threads.
pub fn train_report(seconds: f64, threads: usize, out: &mut dyn FnMut(String)) -> Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let used = threads.clamp(1, cores);
    let mut product = nn::SquareMatmul::new(1024);
    for arch in Arch::ALL {
        let mut t = Trainer::new(TrainConfig {
            arch,
            ..TrainConfig::default()
        })?;
        t.set_threads(threads);
        t.iterate()?;
        t.set_profiling(true);
        let (mut rollout, mut update, mut k) = (0.0, 0.0, 0);
        let (mut whole, mut fastest) = (0.0, f64::INFINITY);
        // One reference product before every iteration: the fastest of each, measured under the
        // same (shared-machine) load, make the ratio.
        let mut rate = 0.0f64;
        while k < 2 || rollout + update < seconds {
            rate = rate.max(product.gflops());
            let start = Instant::now();
            let log = t.iterate()?;
            let took = start.elapsed().as_secs_f64();
            (whole, fastest) = (whole + took, fastest.min(took));
            rollout += log.rollout_seconds;
            update += log.update_seconds;
            k += 1;
        }
        let whole = whole / k as f64;
        let (r, u) = (rollout / k as f64, update / k as f64);
        let c = t.config().clone();
        let samples = c.env.episode_length * c.env.scenarios * c.env.n_uavs;
        out(format!(
            "{arch}: {:.3} s per iteration (rollout {r:.3} s, update {u:.3} s), {:.0} agent-samples/s, {k} iterations, {threads} threads",
            r + u,
            samples as f64 / (r + u)
        ));
        let p = t.phases().expect("profiling is on");
        let per = |x: f64| x / k as f64;
        let serial = p.rollout + p.advantages + p.gather + p.chunks + p.reduce + p.step;
        out(format!(
            "{arch} phases (s per iteration): rollout {:.4}, advantages {:.4}, gather {:.4}, \
             chunks {:.4} [forward {:.4}, losses {:.4}, backward {:.4} thread-s], reduce {:.4}, \
             clip+adam {:.4}, other {:.4}",
            per(p.rollout),
            per(p.advantages),
            per(p.gather),
            per(p.chunks),
            per(p.forward),
            per(p.losses),
            per(p.backward),
            per(p.reduce),
            per(p.step),
            (whole - per(serial)).max(0.0),
        ));
        let flops = iteration_flops(t.model(), &c);
        let floor = flops as f64 / (rate * 1e9 * used as f64);
        out(format!(
            "{arch} floor: {:.2} GFLOP per iteration / (faer 1024^3 f32 Par::Seq {rate:.1} GFLOP/s x {used} of {cores} cores) = {floor:.4} s; fastest iteration {fastest:.4} s = {:.2} x floor (mean {:.2} x)",
            flops as f64 / 1e9,
            fastest / floor,
            whole / floor
        ));
    }
    if threads > 1 {
        let (one, many) = speedup(seconds, threads)?;
        out(format!(
            "gcn-shared speed-up 1 -> {threads} threads: {:.2}x (fastest iterations {one:.4} s and {many:.4} s, taken in turn)",
            one / many
        ));
    }
    Ok(())
}

/// The fastest `gcn-shared` iteration on 1 thread and on `threads` threads, two runs iterated in
/// turn for at least `seconds` so that both see the same load; the two runs have the same bits.
pub fn speedup(seconds: f64, threads: usize) -> Result<(f64, f64)> {
    let mut runs = Vec::with_capacity(2);
    for t in [1, threads] {
        let mut r = Trainer::new(TrainConfig::default())?;
        r.set_threads(t);
        runs.push(r);
    }
    let mut fastest = [f64::INFINITY; 2];
    let (start, mut k) = (Instant::now(), 0);
    while k < 3 || start.elapsed().as_secs_f64() < seconds {
        for (run, best) in runs.iter_mut().zip(&mut fastest) {
            let t0 = Instant::now();
            run.iterate()?;
            // The first iteration warms the buffers up.
            if k > 0 {
                *best = best.min(t0.elapsed().as_secs_f64());
            }
        }
        k += 1;
    }
    Ok((fastest[0], fastest[1]))
}
