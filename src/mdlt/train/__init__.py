"""Training of one MDLT variant on one cross-validation fold (SPEC §5): the `train` stage.

* Windows (`sample_windows`): random training pieces, an END frame t uniform in [0, T-1], the window
  frames [max(0, t-K+1), t] right-padded to K with a validity mask; the pose input is the true poses
  shifted right by one with a zero pose at frame 0 of the piece; `start` is the absolute frame of the
  window's first element. `mdlt.generate` re-reads exactly these windows frame by frame, so training
  and inference index frames identically. All pieces lie back to back in one tensor and a batch is
  one gather, with no per-sample Python loop.
* Targets are wrapped to [-π, π): the model's output tanh·π cannot leave (-π, π), and the retargeted
  q1/q2 are unwrapped for continuity, so an unwrapped target could be out of reach. The loss is plain
  L2 on the real (unpadded) frames, NOT the wrapped difference: the output cannot pass through ±π, so
  the "short way round" a wrapped loss points to is unreachable, and its gradient pushes an output
  near ±π further into tanh's saturation, where it sticks (seen: loss stuck at ~2 rad² for hundreds
  of steps). Within (-π, π) the two agree wherever prediction and target are less than π apart.
* Exposure bias: a model trained on true previous poses only (teacher forcing, the paper) learns to copy
  them, and when it runs free on its own poses it settles on a nearly still pose (measured on an
  earlier embedded data set: teacher-forced AJE 0.06 rad, free-running 0.44, the mean pose 0.30). Two
  options, off in the paper's setting, fight this. `pose_offset` adds one random offset per window
  to the pose input, as a free run drifts, so the model must pull back to what the music says; at
  about the arm's range of motion (0.7 rad) the past poses tell their shape, not where the arm is.
  `rollout_passes` n > 1 replaces the pose input by the model's own poses: n - 1 parallel passes
  without gradient, each feeding the previous pass's outputs (shifted right by one) back in, so that
  window positions 1..n - 1 see exactly what a free run from the window's first pose would feed them
  (a causal model reaches the sequential rollout in K passes); the window's first element keeps the
  true (or zero start) pose. The passes run without dropout, as generation does (`rollout_dropout`:
  with the step's dropout, which costs MDLT-T twice as much); MDLT-T runs its encoder once for all
  passes. At n = 3 (the default; 4 scored the same on the selection pieces, docs/pipeline.md) a step
  costs 1.1-1.4 (MDLT-T) and 1.65 (MDLT-M) times a teacher-forced one (bench/train.py).
* Tempogram dropout (`tempogram_dropout`, off in the paper's setting): the tempogram is 384 of the
  438 features, and with few training pieces of constant tempo it is a fingerprint of the piece; a
  held-out piece at a tempo no training piece has gets a tempogram outside the fitted range. Replacing
  it by a constant in a share of the training windows makes the model predict from the other
  features as well (docs/pipeline.md).
* Velocity loss (`velocity_weight`, 0 in the paper's setting): adds the weighted squared error of the
  frame-to-frame changes against the true ones (wrapped), over pairs of real frames. A model that
  follows the frame features frame by frame jitters (docs/pipeline.md); this pulls it towards the
  dance's own smoothness within each training window.
* Swing loss (`swing_weight`, per variant, 0 in the paper's setting): adds the weighted squared error
  of each window's per-joint standard deviation over its real frames against the true one's
  (unwrapped across ±π). Where the music allows several dances (a genre's own swing direction), L2
  alone predicts their mean, which hardly moves; this term asks for the dance's amplitude whatever its
  direction. The weight is per variant because the spread's square, what the term measures, is about
  five times as large over a 120-frame window (MDLT-M) as over a 20-frame one (MDLT-T); chosen on
  selection pieces (docs/pipeline.md).
* Precision (`precision`, float32 in the paper's setting and by default): bfloat16 runs the step's
  forward passes under torch.autocast, so matrix products take bfloat16 inputs (float32 sums) while
  the weights, Adam, the loss, the pose head, the residual streams and MDLT-M's scan stay float32.
  Faster on hardware with bfloat16 instructions, slower without; on the selection pieces it scored
  the same AJE and a lower BAS (docs/pipeline.md).
* A fresh model starts at the training mean pose (`start_at_pose`, off in the paper's setting): small
  output weights and the output bias at atanh(mean / π), so its first validation is the mean-pose
  baseline, not a random pose.
* The feature normaliser is fitted on the fold's training tracks only and saved in every checkpoint.
* Validation every `eval_every` steps (and at the end): batched autoregressive generation (MDLT-T with
  `val_generation`) of the fold's `select` tracks, mean AJE and paper FID over them; `best.pt` keeps
  the best select AJE. Without a selection set (folds.select_pieces: []), best.pt is the latest
  checkpoint. The fold's `test` tracks are generated too, for one figure only: the paper's selection
  rule, the lowest test AJE over training (`paper_aje`, optimistic by construction, reported as such);
  they choose nothing.
* Resume: `last.pt` (weights, optimiser, normaliser, step, RNG states) is written at every validation;
  `run.json` records what the run is. A new run in the same folder continues from `last.pt` when
  run.json matches (same variant, model, training settings, fold tracks and training/model code;
  `steps`, `eval_every`, `device`, threads and logging may differ, so a finished run can be extended);
  otherwise it starts afresh and replaces the folder's checkpoints and curves.
* `summary.json`: the best step, its select AJE, and the paper's figure with its step.

    config.py     TrainConfig (params.yaml: train)
    data.py       TrackSet, the window sampler, a fold's tables
    objective.py  the start pose, the rollout passes, the window loss
    resume.py     the run's identity (code fingerprint), RNG states, files of a continued run
    loop.py       train_fold: prepare, resume or start, step, validate, checkpoint
"""

from mdlt.train.config import TrainConfig, VariantWeights
from mdlt.train.data import (
    TrackSet,
    Windows,
    draw_window_ends,
    drop_tempogram,
    gather_windows,
    load_fold,
    sample_windows,
)
from mdlt.train.loop import keep_freed_memory, mean_scores, train_fold, validate
from mdlt.train.objective import precision, rollout_inputs, start_at_pose, window_loss

__all__ = [
    "TrackSet",
    "TrainConfig",
    "VariantWeights",
    "Windows",
    "draw_window_ends",
    "drop_tempogram",
    "gather_windows",
    "load_fold",
    "keep_freed_memory",
    "mean_scores",
    "precision",
    "rollout_inputs",
    "sample_windows",
    "start_at_pose",
    "train_fold",
    "validate",
    "window_loss",
]
