//! Generalised advantage estimation (docs/scenario.md §3) for fixed-length episodes that end by a
//! time limit.

/// Writes advantages and returns for `steps` time steps of `width` parallel agents, laid out
/// time-major (`t * width + k`). `values` holds V(s_t) for every step and `bootstrap` holds
/// V(s_T) of the state after the last step: the episode ends by its time limit, not in a
/// terminal state, so the last step is bootstrapped rather than cut (docs/scenario.md §3).
///
/// delta_t = r_t + gamma V(s_{t+1}) - V(s_t); A_t = delta_t + gamma lambda A_{t+1};
/// return_t = A_t + V(s_t).
#[allow(clippy::too_many_arguments)]
pub fn gae(
    rewards: &[f64],
    values: &[f64],
    bootstrap: &[f64],
    width: usize,
    gamma: f64,
    lambda: f64,
    advantages: &mut [f64],
    returns: &mut [f64],
) {
    let steps = rewards.len() / width;
    assert!(
        rewards.len() == steps * width
            && values.len() == rewards.len()
            && bootstrap.len() == width
            && advantages.len() == rewards.len()
            && returns.len() == rewards.len(),
        "gae: inconsistent buffer lengths"
    );
    for (k, &last) in bootstrap.iter().enumerate() {
        let mut next_value = last;
        let mut next_adv = 0.0;
        for t in (0..steps).rev() {
            let at = t * width + k;
            let delta = rewards[at] + gamma * next_value - values[at];
            next_adv = delta + gamma * lambda * next_adv;
            advantages[at] = next_adv;
            returns[at] = next_adv + values[at];
            next_value = values[at];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn matches_a_hand_computed_three_step_trajectory() {
        // One agent, rewards 1, 2, 3; values 0.5, 1.0, 1.5; bootstrap V(s_3) = 2.
        let (g, l) = (0.9, 0.5);
        let (mut a, mut r) = ([0.0; 3], [0.0; 3]);
        gae(
            &[1.0, 2.0, 3.0],
            &[0.5, 1.0, 1.5],
            &[2.0],
            1,
            g,
            l,
            &mut a,
            &mut r,
        );
        let d2 = 3.0 + 0.9 * 2.0 - 1.5; // 3.3
        let d1 = 2.0 + 0.9 * 1.5 - 1.0; // 2.35
        let d0 = 1.0 + 0.9 * 1.0 - 0.5; // 1.4
        let a2 = d2;
        let a1 = d1 + 0.45 * a2;
        let a0 = d0 + 0.45 * a1;
        assert_eq!(a, [a0, a1, a2]);
        assert_eq!(r, [a0 + 0.5, a1 + 1.0, a2 + 1.5]);
        assert!((a2 - 3.3).abs() < 1e-12 && (a1 - 3.835).abs() < 1e-12);
        assert!((a0 - 3.12575).abs() < 1e-12);
    }

    #[test]
    fn agents_are_independent_and_lambda_one_gives_discounted_returns() {
        // Two agents interleaved time-major; lambda = 1 makes the return the discounted sum
        // of rewards plus the discounted bootstrap, whatever the values.
        let rewards = [1.0, 10.0, 1.0, 10.0];
        let values = [3.0, -4.0, 7.0, 0.25];
        let (mut a, mut r) = ([0.0; 4], [0.0; 4]);
        gae(&rewards, &values, &[5.0, -1.0], 2, 0.5, 1.0, &mut a, &mut r);
        assert_eq!(r[2], 1.0 + 0.5 * 5.0);
        assert_eq!(r[3], 10.0 - 0.5);
        assert!((r[0] - (1.0 + 0.5 * 1.0 + 0.25 * 5.0)).abs() < 1e-12);
        assert!((r[1] - (10.0 + 0.5 * 10.0 - 0.25)).abs() < 1e-12);
    }
}
