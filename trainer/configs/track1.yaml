# forage-train track1: the Track 1 recipe within a time budget.
#   forage-train track1 --minutes 60 --seed 1 --out runs/track1-seed1
# Phase 1 trains the seed's backbone (simple-norm) until phase1_decisions or phase1_share
# of the budget, whichever comes first (the learning rate falls linearly to 0 at the
# earlier); the rest evaluates every checkpoint (d = 5, all five conditions, sampled
# actions) and the two chosen ones under the harsh look. phase2_share above 0 adds the
# seed's phase 2, the GLU model (simple-glu-norm) from phase 1's checkpoint chosen on
# normal + fog, for at most that share (the seed's split: phase1_share 0.6, phase2_share
# 0.33; README: with the shards phase 2 raised the best score on none of seeds 1-3). The
# phases' PPO settings are the two ML-Agents files below; their max_steps is replaced by
# the budget. members: 2 trains phase 1 twice, one run after the other (the second with
# seed + 1), each with half of phase 1's time (27 minutes of 60) or of --decisions, and
# the protocols choose among the pairs of checkpoints acting as one agent (eval --with).
phase1: track1-phase1.yaml
phase2: track1-phase2.yaml
phase1_share: 0.9            # both members' time: a deadline for machines slower than ~390 decisions/s; the rest evaluates (8-12 s per checkpoint or pair on 2 cores)
phase2_share: 0              # phase 1 alone (README: "six epochs, capped")
phase1_decisions: 629032     # six epochs' held-out peak comes at a count of decisions (README: seeds 1-3, (a) 0.878)
phase2_decisions: null       # with phase2_share > 0: none, its share alone
arenas: 16                    # the seed's 8-16: each arena's curriculum reaches d = 5 in time
conditions: normal,fog        # the training pair only: clutter, contrast, RDK are held out
checkpoints_per_phase: 5
eval_episodes: 100
eval_arenas_per_condition: 10
eval_seed: 1000000            # evaluation arenas 1,000,000..1,000,050, never trained on
glu_start: near-identity      # phase 2's new GLU block passes phase 1's features on (fresh: the seed's)
pair_tolerance: 0.01           # (a): the earliest checkpoint within 1 point of the best normal + fog success
members: 2                    # README: ten pairs of seeds 3-7, (a) 0.877 against their members' 0.821; ~21 minutes each alone on 2 cores
