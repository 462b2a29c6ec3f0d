"""Layer 7, the checks: `certify.py` (exact, on the packed field's own arrays)
and `sampled.py` (`check_field`: rollouts, collisions of states and chords)."""
