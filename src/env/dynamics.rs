//! The UAV dynamics of one step (paper §3.1.2, docs/scenario.md §1.3): the action's acceleration,
//! drag, the speed limit, the move, and the walls.

use super::config::EnvConfig;
use super::state::Swarm;
use super::{ACTIONS, Thrust};

/// Moves every UAV by its action (actions already checked to be in range), remembering the
/// positions before the move and clearing this step's undo marks.
pub(super) fn integrate(cfg: &EnvConfig, actions: &[usize], swarm: &mut Swarm) {
    swarm.prev_pos.copy_from_slice(&swarm.pos);
    swarm.prev_vel.copy_from_slice(&swarm.vel);
    swarm.undone.iter_mut().for_each(|u| *u = false);
    for ((&a, p), v) in actions.iter().zip(&mut swarm.pos).zip(&mut swarm.vel) {
        (*p, *v) = move_uav(cfg, a, *p, *v);
    }
}

/// v' = drag v + a dt; if |v'| > v_max then v' = v' (v_max / |v'|); p' = p + v' dt; then walls.
pub(super) fn move_uav(
    cfg: &EnvConfig,
    action: usize,
    p: [f64; 2],
    v: [f64; 2],
) -> ([f64; 2], [f64; 2]) {
    let (dt, vmax) = (cfg.dt, cfg.v_max);
    let (thrust, dir) = ACTIONS[action];
    let mag = match thrust {
        Thrust::Zero => 0.0,
        Thrust::Low => cfg.accel_low,
        Thrust::High => cfg.accel_high,
    };
    let [mut vx, mut vy] = v;
    vx = cfg.drag * vx + mag * dir[0] * dt;
    vy = cfg.drag * vy + mag * dir[1] * dt;
    let speed = (vx * vx + vy * vy).sqrt();
    if speed > vmax {
        let s = vmax / speed;
        vx *= s;
        vy *= s;
    }
    let (x, vx) = wall(p[0] + vx * dt, vx, cfg.map_size);
    let (y, vy) = wall(p[1] + vy * dt, vy, cfg.map_size);
    ([x, y], [vx, vy])
}

/// Clamps one coordinate to [0, map]; where it was clamped, the velocity component pointing
/// into the wall becomes 0.
fn wall(x: f64, v: f64, map: f64) -> (f64, f64) {
    if x < 0.0 {
        (0.0, v.max(0.0))
    } else if x > map {
        (map, v.min(0.0))
    } else {
        (x, v)
    }
}
