//! The arm's pose for the demo's figures: the twin replays an episode's pressure commands from
//! rest, and [`Twin::shape`] gives its backbone (both PCC sections, SPEC §3).

use pcm_core::{Dynamics, Pressures};
use pcm_twin::{ArmShape, Twin};

/// Backbone points per section in the pose figures.
pub const POINTS: usize = 24;

/// The twin's shape after the pressure commands `commands`, from rest (`seed`: the twin's
/// camera noise, which does not move the backbone).
pub fn replay(commands: &[Pressures], seed: u64) -> anyhow::Result<ArmShape> {
    let mut twin = Twin::default();
    twin.reset(&[0.0; 6], seed)?;
    for c in commands {
        twin.step(c)?;
    }
    Ok(twin.shape(POINTS))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_replayed_backbone_ends_at_the_twins_tip() {
        let cmd = [300.0, 0.0, 0.0, 0.0, 200.0, 0.0];
        let mut twin = Twin::default();
        twin.reset(&[0.0; 6], 1).unwrap();
        for _ in 0..10 {
            twin.step(&cmd).unwrap();
        }
        let s = replay(&[cmd; 10], 1).unwrap();
        assert_eq!(s.sections[0][0], [0.0; 3]);
        let (tip, want) = (s.tip(), twin.true_tip());
        for k in 0..3 {
            assert!((tip[k] - want[k]).abs() < 1e-9, "{tip:?} vs {want:?}");
        }
        assert!(tip[0].abs() > 10.0, "the arm bends: {tip:?}");
    }
}
