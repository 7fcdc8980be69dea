# The mdlt pipeline. Each stage runs a thin script in stages/ that calls the library in src/mdlt/;
# every stage depends on the whole package folder, so that any library change re-runs what may use it
# (imports are transitive), and on exactly the params it reads.
stages:
  params:
    # Checks every section of params.yaml on any change to it: the stages below depend on the keys they
    # read, so a misspelt or misplaced key would otherwise re-run nothing and be silently ignored.
    cmd: python stages/params.py
    deps:
      - stages/params.py
      - src/mdlt
    params:
      - params.yaml:
  download:
    cmd: python stages/download.py --out data/raw/${dataset}
    deps:
      - stages/download.py
      - src/mdlt
    params:
      - dataset
      - data.${dataset}
    outs:
      - data/raw/${dataset}
  features:
    cmd: >-
      python stages/features.py --raw data/raw/${dataset} --out data/features/${dataset}.parquet
      --report data/features/${dataset}.report.json
    deps:
      - stages/features.py
      - src/mdlt
      - data/raw/${dataset}
    params:
      - dataset
      - features.fps.${dataset}
      - features.hop
      - features.n_fft
      - features.n_mels
      - features.n_mfcc
      - features.delta_width
      - features.hpss_kernel
      - features.chroma_octaves
      - features.onset_aggregate
      - features.tempogram_win
      - features.resample
      - features.min_seconds
      - features.silence_dbfs
      - features.skip_bad
      - features.jobs
      - features.chunk_seconds
    outs:
      - data/features/${dataset}.parquet
      - data/features/${dataset}.report.json
  retarget:
    # Also the other dances of each music piece (AIST++ layout: other dancers), the evaluation's human reference.
    cmd: >-
      python stages/retarget.py --raw data/raw/${dataset} --out data/angles/${dataset}.parquet
      --dancers-out data/angles/${dataset}.dancers.parquet
    deps:
      - stages/retarget.py
      - src/mdlt
      - data/raw/${dataset}
    params:
      - dataset
      - retarget.max_nan_gap_s
      - retarget.skeleton
      - retarget.smpl_model_dir
      - retarget.smpl_gender
      - retarget.jobs
    outs:
      - data/angles/${dataset}.parquet
      - data/angles/${dataset}.dancers.parquet
  sync:
    cmd: >-
      python stages/sync.py --features data/features/${dataset}.parquet --angles data/angles/${dataset}.parquet
      --out data/pairs/${dataset}.parquet --sidecar data/pairs/${dataset}.json
      --dancers data/angles/${dataset}.dancers.parquet --dancers-out data/pairs/${dataset}.dancers.parquet
    deps:
      - stages/sync.py
      - src/mdlt
      - data/features/${dataset}.parquet
      - data/angles/${dataset}.parquet
      - data/angles/${dataset}.dancers.parquet
    params:
      - dataset
      - features.fps.${dataset}
    outs:
      - data/pairs/${dataset}.parquet
      - data/pairs/${dataset}.json
      - data/pairs/${dataset}.dancers.parquet
  folds:
    cmd: python stages/folds.py --pairs-info data/pairs/${dataset}.json --out data/folds/${protocol}.json
    deps:
      - stages/folds.py
      - src/mdlt
      - data/pairs/${dataset}.json
    params:
      - protocol
      - folds
    outs:
      - data/folds/${protocol}.json
  train:
    # One run per variant, fold and seed. The model folder persists (DVC does not delete it before a re-run),
    # so a killed or extended run continues from its last.pt when run.json matches (src/mdlt/train/);
    # any other change starts that run afresh.
    matrix:
      variant: [transformer, mamba]
      fold: ${train.folds}
      seed: ${train.seeds}
    cmd: >-
      python stages/train.py --pairs data/pairs/${dataset}.parquet --folds data/folds/${protocol}.json
      --fold ${item.fold} --variant ${item.variant} --seed ${item.seed}
      --out data/models/${item.variant}-${item.fold}-s${item.seed}
    deps:
      - stages/train.py
      - src/mdlt
      - data/pairs/${dataset}.parquet
      - data/folds/${protocol}.json
    params:
      - dataset
      - features.fps.${dataset}
      - features.hop
      - features.n_fft
      - features.n_mels
      - features.n_mfcc
      - features.delta_width
      - features.hpss_kernel
      - features.chroma_octaves
      - features.onset_aggregate
      - features.tempogram_win
      - features.resample
      - features.min_seconds
      - features.silence_dbfs
      - features.skip_bad
      - model.${item.variant}
      - train.steps
      - train.eval_every
      - train.batch_size
      - train.lr
      - train.device
      - train.val_generation
      - train.start_at_pose
      - train.rollout_passes
      - train.rollout_dropout
      - train.precision
      - train.pose_offset
      - train.tempogram_dropout
      - train.velocity_weight
      - train.swing_weight.${item.variant}
    outs:
      - data/models/${item.variant}-${item.fold}-s${item.seed}:
          persist: true
  evaluate:
    matrix:
      variant: [transformer, mamba]
      fold: ${train.folds}
      seed: ${train.seeds}
    cmd: >-
      python stages/evaluate.py --model data/models/${item.variant}-${item.fold}-s${item.seed}/best.pt
      --pairs data/pairs/${dataset}.parquet --dancers data/pairs/${dataset}.dancers.parquet
      --folds data/folds/${protocol}.json --fold ${item.fold}
      --out data/eval/${item.variant}-${item.fold}-s${item.seed}.json
      --angles data/eval/${item.variant}-${item.fold}-s${item.seed}.parquet
      --deployed data/eval/${item.variant}-${item.fold}-s${item.seed}.deployed.parquet
    deps:
      - stages/evaluate.py
      - src/mdlt
      - data/models/${item.variant}-${item.fold}-s${item.seed}/best.pt
      - data/pairs/${dataset}.parquet
      - data/pairs/${dataset}.dancers.parquet
      - data/folds/${protocol}.json
    params:
      - dataset
      - protocol
      - evaluate
      - deploy
      - robot
    outs:
      - data/eval/${item.variant}-${item.fold}-s${item.seed}.json
      - data/eval/${item.variant}-${item.fold}-s${item.seed}.parquet
      - data/eval/${item.variant}-${item.fold}-s${item.seed}.deployed.parquet
  other_music:
    # Music the embedded generator did not make, for dance_range below.
    cmd: python stages/other_music.py --out data/raw/other_music
    deps:
      - stages/other_music.py
      - src/mdlt
    params:
      - other_music.seconds
      - other_music.sample_rate
      - other_music.seed
    outs:
      - data/raw/other_music
  dance_range:
    # Each fold's best checkpoint dances to that music as `mdlt dance` does: the arm's range and the safety
    # filter's share, beside the same of its test pieces (the evaluate stage's angles) and their true dances.
    matrix:
      variant: [transformer, mamba]
      fold: ${train.folds}
      seed: ${train.seeds}
    cmd: >-
      python stages/dance_range.py --model data/models/${item.variant}-${item.fold}-s${item.seed}/best.pt
      --clips data/raw/other_music --pairs data/pairs/${dataset}.parquet
      --generated data/eval/${item.variant}-${item.fold}-s${item.seed}.deployed.parquet
      --out data/dance_range/${item.variant}-${item.fold}-s${item.seed}.json
    deps:
      - stages/dance_range.py
      - src/mdlt
      - data/models/${item.variant}-${item.fold}-s${item.seed}/best.pt
      - data/raw/other_music
      - data/pairs/${dataset}.parquet
      - data/eval/${item.variant}-${item.fold}-s${item.seed}.deployed.parquet
    params:
      - dance
      - deploy
      - robot
      - other_music.swing_seconds
      - other_music.jobs
    outs:
      - data/dance_range/${item.variant}-${item.fold}-s${item.seed}.json
  report:
    cmd: >-
      python stages/report.py --evals data/eval --models data/models --pairs data/pairs/${dataset}.parquet
      --audio data/raw/${dataset}/audio --dance-range data/dance_range --out reports
    deps:
      - stages/report.py
      - src/mdlt
      - data/eval
      - data/dance_range
      - data/models
      - data/pairs/${dataset}.parquet
      - data/raw/${dataset}
    params:
      - dataset
      - protocol
      - train.folds
      - train.seeds
      - report
      - robot
    outs:
      - reports/metrics.json:
          cache: false
      - reports/headline.json:
          cache: false
      - reports/pieces.parquet:
          cache: false
      - reports/index.md:
          cache: false
      - reports/index.html:
          cache: false
      - reports/media

# The DVC metrics file is the headline alone (about 20 numbers), so that `dvc exp show` and `dvc metrics diff`
# fit a terminal; the full tables are reports/metrics.json and reports/pieces.parquet.
metrics:
  - reports/headline.json

# Training curves (dvclive, one folder per run): `dvc plots show`, `dvc plots diff`. Every fold and the
# seeds 0 and 1 are listed; the runs the pipeline did not train (train.folds, train.seeds) are reported
# missing and skipped.
plots:
  - data/models/transformer-0-s0/live/plots/metrics:
      x: step
  - data/models/transformer-0-s1/live/plots/metrics:
      x: step
  - data/models/transformer-1-s0/live/plots/metrics:
      x: step
  - data/models/transformer-1-s1/live/plots/metrics:
      x: step
  - data/models/transformer-2-s0/live/plots/metrics:
      x: step
  - data/models/transformer-2-s1/live/plots/metrics:
      x: step
  - data/models/transformer-3-s0/live/plots/metrics:
      x: step
  - data/models/transformer-3-s1/live/plots/metrics:
      x: step
  - data/models/transformer-4-s0/live/plots/metrics:
      x: step
  - data/models/transformer-4-s1/live/plots/metrics:
      x: step
  - data/models/transformer-5-s0/live/plots/metrics:
      x: step
  - data/models/transformer-5-s1/live/plots/metrics:
      x: step
  - data/models/mamba-0-s0/live/plots/metrics:
      x: step
  - data/models/mamba-0-s1/live/plots/metrics:
      x: step
  - data/models/mamba-1-s0/live/plots/metrics:
      x: step
  - data/models/mamba-1-s1/live/plots/metrics:
      x: step
  - data/models/mamba-2-s0/live/plots/metrics:
      x: step
  - data/models/mamba-2-s1/live/plots/metrics:
      x: step
  - data/models/mamba-3-s0/live/plots/metrics:
      x: step
  - data/models/mamba-3-s1/live/plots/metrics:
      x: step
  - data/models/mamba-4-s0/live/plots/metrics:
      x: step
  - data/models/mamba-4-s1/live/plots/metrics:
      x: step
  - data/models/mamba-5-s0/live/plots/metrics:
      x: step
  - data/models/mamba-5-s1/live/plots/metrics:
      x: step
