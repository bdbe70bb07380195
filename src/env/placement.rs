//! Initial placement (docs/scenario.md §1.1; paper §3.1, §4.2): terminals by layout, then a
//! connected swarm. Every loop of redraws is bounded, so a config that cannot be placed is an
//! error, never a hang.

use super::config::{EnvConfig, TerminalLayout};
use super::dist2;
use crate::error::{Error, Result};
use crate::rng;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

fn uniform_point(rng: &mut ChaCha8Rng, map: f64) -> [f64; 2] {
    [rng.random::<f64>() * map, rng.random::<f64>() * map]
}

/// Terminals uniform on the map (§4.2) or in Gaussian clusters (ours, after Soft-DRGN).
pub(super) fn place_terminals(
    cfg: &EnvConfig,
    rng: &mut ChaCha8Rng,
    out: &mut [[f64; 2]],
) -> Result<()> {
    let map = cfg.map_size;
    match cfg.terminal_layout {
        TerminalLayout::Uniform => out.iter_mut().for_each(|p| *p = uniform_point(rng, map)),
        TerminalLayout::Clustered {
            clusters,
            sigma,
            separation,
        } => {
            let centres = cluster_centres(cfg, rng, clusters, separation)?;
            let s = sigma * map;
            for (k, p) in out.iter_mut().enumerate() {
                let (r, th) = rng::box_muller(rng);
                let c = centres[k % clusters];
                *p = [
                    (c[0] + s * r * th.cos()).clamp(0.0, map),
                    (c[1] + s * r * th.sin()).clamp(0.0, map),
                ];
            }
        }
    }
    Ok(())
}

/// Cluster centres stay at least this fraction of the map side from every edge, as in the
/// public Soft-DRGN code (centres in [0.15, 0.85] of the map): a centre near an edge would clip a
/// large share of its terminals onto the edge (16.5% of all terminals on average, up to 45%,
/// with centres anywhere on the map).
pub(super) const CENTRE_MARGIN: f64 = 0.15;

/// `clusters` centres uniform on the square `[CENTRE_MARGIN, 1 - CENTRE_MARGIN] * map`, each at
/// least `separation * map` from the others.
fn cluster_centres(
    cfg: &EnvConfig,
    rng: &mut ChaCha8Rng,
    clusters: usize,
    separation: f64,
) -> Result<Vec<[f64; 2]>> {
    let map = cfg.map_size;
    let min_d2 = (separation * map).powi(2);
    let (lo, inner) = (CENTRE_MARGIN * map, (1.0 - 2.0 * CENTRE_MARGIN) * map);
    let mut centres: Vec<[f64; 2]> = Vec::with_capacity(clusters);
    for c in 0..clusters {
        let fits = |p: [f64; 2]| centres.iter().all(|&q| dist2(p, q) >= min_d2);
        let Some(p) = (0..cfg.placement_redraws)
            .map(|_| {
                let [x, y] = uniform_point(rng, inner);
                [lo + x, lo + y]
            })
            .find(|&p| fits(p))
        else {
            return Err(Error::Placement(format!(
                "cluster centre {c} could not be placed after {} redraws",
                cfg.placement_redraws
            )));
        };
        centres.push(p);
    }
    Ok(centres)
}

/// A connected swarm (§4.2): UAV 0 uniform; each next UAV area-uniform in the comm disc of an
/// already placed UAV picked uniformly at every redraw, redrawn if off the map or closer than
/// `min_separation` to a placed UAV.
pub(super) fn place_uavs(
    cfg: &EnvConfig,
    rng: &mut ChaCha8Rng,
    pos: &mut [[f64; 2]],
) -> Result<()> {
    let (map, range) = (cfg.map_size, cfg.comm_range);
    let (min2, range2) = (cfg.min_separation.powi(2), range * range);
    pos[0] = uniform_point(rng, map);
    for k in 1..cfg.n_uavs {
        let mut placed = false;
        for _ in 0..cfg.placement_redraws {
            let anchor = pos[rng.random_range(0..k)];
            let r = range * rng.random::<f64>().sqrt();
            let th = std::f64::consts::TAU * rng.random::<f64>();
            let p = [anchor[0] + r * th.cos(), anchor[1] + r * th.sin()];
            let on_map = (0.0..=map).contains(&p[0]) && (0.0..=map).contains(&p[1]);
            // The link test uses the same squared distance as the graph, so rounding can
            // never make a placed UAV unlinked from its anchor.
            if on_map && dist2(anchor, p) <= range2 && pos[..k].iter().all(|&q| dist2(p, q) >= min2)
            {
                pos[k] = p;
                placed = true;
                break;
            }
        }
        if !placed {
            return Err(Error::Placement(format!(
                "UAV {k} could not be placed after {} redraws (map {map}, min_separation {})",
                cfg.placement_redraws, cfg.min_separation
            )));
        }
    }
    Ok(())
}
