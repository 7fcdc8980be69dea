# mdlt parameters: the one source of configuration for `dvc repro` and `dvc exp run -S key=value`.

# Which data set the pipeline runs on: synthetic (embedded, generated offline), aistpp, phantomdance.
dataset: synthetic

data:
  synthetic:
    seed: 0                 # same seed, same files byte for byte
    genres: [BR, HO, JS]    # AIST++ genre codes (BR PO LO MH LH HO WA KR JS JB)
    pieces: 6               # pieces per genre (music ids m<G>0 .. m<G>5)
    seconds: [15, 30]       # range of piece durations in seconds
    sample_rate: 22050      # of the generated WAV files (the features stage resamples)
    varied: true            # each piece its own mix, timbre, lead line, saturation, noise and level
                            # (docs/synthetic.md); false: one production for every piece (the earlier set)
  aistpp:                   # docs/data.md: sources, terms, disk space, what the stage writes
    root: null              # an unpacked AIST++ copy (annotations/, audio/); null = download the archives
    genres: null            # genre codes to keep, e.g. [BR, JS]; null = all 10 (60 pairs)
    download_dir: null      # downloads are kept (and resumed) here; null = $XDG_CACHE_HOME/mdlt or ~/.cache/mdlt
    manifest: manifests/downloads.json  # sizes + SHA-256 of downloads: recorded on first download, then enforced
    annotations:            # the AIST++ annotation archive (Google, CC BY 4.0)
      file: aistpp_fullset.zip
      mirrors:              # tried in order; add your own copies after the official address
        - https://storage.googleapis.com/aist_plusplus_public/20210308/fullset.zip
    music:                  # the AIST Dance Video Database music (AIST, its own terms of use)
      file: aistdancedb_wav.zip
      mirrors:
        - https://aistdancedb.ongaaccel.jp/v1.0.0/audio/wav.zip
    retries: 4              # further attempts per mirror after a broken transfer or a 5xx answer
    backoff_s: 1.0          # wait before retry k: backoff_s * 2**k seconds
    timeout_s: 20.0         # socket timeout (connect, and each read)
  phantomdance:             # distributed through file-hosting links: give one of these (docs/data.md)
    root: null              # the unpacked data set (a folder holding motion/ and music/)
    archive: null           # or the zip downloaded from the data set's page

# Audio features (SPEC §3, docs/features.md): 438 per frame, frame i at time i/fps.
features:
  fps:                      # feature frames per second, per data set; audio is resampled to fps × hop Hz
    synthetic: 60
    aistpp: 60
    phantomdance: 30        # the paper's rate for PhantomDance
  hop: 512                  # samples between frames at fps × hop Hz (60 × 512 = 30 720 Hz)
  n_fft: 2048               # STFT window of the mel spectrograms and the harmonic/percussive split
  n_mels: 128               # mel bands of the MFCC and onset spectrograms
  n_mfcc: 20                # MFCCs, and as many deltas
  delta_width: 3            # frames in the MFCC delta filter (odd)
  hpss_kernel: 31           # median filter length of the harmonic/percussive split
  chroma_octaves: 7         # constant-Q octaves above C1 for the chroma
  onset_aggregate: mean     # onset strength across mel bands: mean or median
  tempogram_win: 384        # tempogram window in frames (= tempo columns)
  resample: soxr_hq         # librosa resampler
  min_seconds: 1.0          # shorter audio is an error
  silence_dbfs: -60.0       # audio whose peak is below this level is an error (silent)
  skip_bad: false           # true: leave bad pieces out with a warning, listed in the report
  jobs: 0                   # worker processes; 0 = all cores
  chunk_seconds: 60         # longer pieces are computed in chunks of this length (bounded memory, same result)

# Retargeting (SPEC §4.1, docs/retargeting.md): the dancer's right arm -> UR3 joint angles q1..q4.
retarget:
  max_nan_gap_s: 0.1        # NaN frames in gaps up to this long (seconds) are interpolated and reported; longer: error
  skeleton: calibrated      # bundled rest skeleton: calibrated (on AIST++ keypoints3d, docs/retargeting.md) or anthropometric
  smpl_model_dir: null      # folder with SMPL_<GENDER>.pkl (smplx format) for exact joints; null = the bundled skeleton
  smpl_gender: neutral      # which SMPL model file: neutral, male or female
  jobs: 0                   # worker processes over tracks; 0 = all cores

# The UR3 (SPEC §4.3, src/mdlt/robot/): limits enforced on trajectories, the held wrist joints, rendering.
# Joint order: shoulder_pan, shoulder_lift, elbow, wrist_1, wrist_2, wrist_3.
robot:
  position_limits_deg: [360, 360, 180, 360, 360, 360]       # ± per joint
  velocity_limits_deg_s: [180, 180, 180, 360, 360, 360]     # UR3 data sheet: 180°/s base/shoulder/elbow, 360°/s wrists
  # From the UR3/CB3 user manual's stopping times (stop category 0 from 183°/s: base 159 ms, shoulder
  # 154 ms, elbow 92 ms); the manual gives no wrist figure, so the wrists take the elbow's.
  acceleration_limits_deg_s2: [1150, 1190, 1990, 1990, 1990, 1990]
  wrist_2: 0.0              # rad, held fixed while q1..q4 drive the first four joints
  wrist_3: 0.0              # rad
  render:
    width: 480              # pixels
    height: 480
    lookat: [0.0, 0.0, 0.15]  # metres in the robot base frame (the shoulder)
    distance: 1.6           # metres from lookat
    azimuth: 90.0           # degrees; 90 looks at the dancer's front
    elevation: -12.0        # degrees; negative looks down

# Cross-validation (SPEC §6, src/mdlt/folds.py): aistpp-genre (per genre, one piece out),
# aistpp-all (one piece per genre out), or phantomdance (contiguous blocks of sorted ids).
# The synthetic set uses the AIST++ protocols over its genres. Every fold has three disjoint sets:
# test (the protocol's held-out pieces, scored once by evaluate), select (a pool held aside, the same
# for every fold and tested by none: best.pt and every tuning decision) and train (the rest).
protocol: aistpp-all
folds:
  phantomdance_folds: 10    # number of blocks for the phantomdance protocol (the 234 ids left: 23 or 24 each)
  select_pieces: [5]        # piece numbers (0-5, mBR5 is 5) held aside in every genre as the select pool (AIST++
                            # protocols; the folds test the others); [] = none: best.pt is the last checkpoint
  phantomdance_select: 26   # ids of 260 held aside as the select pool (phantomdance protocol); 0 = none
  select_seed: 0            # seeds which ids are drawn for the phantomdance select pool

# Models (SPEC §5, src/mdlt/models/): the paper's architectures. `mdlt model-info` prints their sizes.
model:
  transformer:              # MDLT-T: encoder (audio) - decoder (previous poses) Transformer
    d_model: 128            # embedding and layer width
    encoder_layers: 6
    decoder_layers: 6
    heads: 8                # attention heads (divide d_model)
    feedforward: 2048       # hidden units of each block's feed-forward layer
    dropout: 0.1
    context: 20             # K: frames per window, in training and generation
    max_positions: 8001     # positional vocabulary: longest piece in frames + 1 (paper: up to 8000); longer
                            # pieces are generated with the window shifted to the vocabulary's end
    position_init_std: 0.02 # initial positional embedding std (paper: 1.0, nn.Embedding's default)
    causal_encoder: true    # encoder self-attention causal (paper: false, bidirectional)
    causal_cross_attention: true  # decoder frame j sees the audio up to j only (paper: false, all frames)
    frame_gain: 4.0         # audio embedding input gains about 0.5 (the middle of the normalised range) for
    tempogram_gain: 0.25    # the 54 frame features and the 384 tempogram columns (paper: 1, 1; see
                            # src/mdlt/models/embedding.py and docs/pipeline.md: they decide what a short run learns)
  mamba:                    # MDLT-M: Mamba blocks over summed audio and previous-pose embeddings
    d_model: 128
    layers: 6               # Mamba blocks
    d_state: 16             # SSM state per channel
    d_conv: 4               # causal convolution width
    expand: 2               # inner width = expand * d_model
    dropout: 0.1
    context: 120            # K: frames per training window (generation runs the whole piece recurrently)
    frame_gain: 4.0         # audio embedding input gains, as for MDLT-T (paper: 1, 1)
    tempogram_gain: 0.25

# The one deployment chain (SPEC §6 `deployed`, src/mdlt/deploy/): what runs between a model's output and the
# robot, in this order, for `mdlt dance`, --stream and the evaluation's `deployed` layer, applied to every
# method alike. The evaluation's headline (`own`) is the model's output without it. 0 (false) turns a step off.
deploy:
  dynamics_fraction: 0.8    # project: each frame within this fraction of the UR3's velocity and acceleration limits
                            # from the frame before (causal; live too)
  smoothing_s: 0.1          # smooth: σ (s) of a zero-phase Gaussian (live: each frame given out 4σ later)
  widening:                 # widen: the arm's slow moves (its centre) scaled up about the piece's mean, the motion on
                            # the scale of beats kept, less where `limit_fraction` of the limits requires (offline)
    floor: 0.8              # until the arm's spread is this share of the training dances'
    seconds: 1.0            # σ (s) of the Gaussian that takes the slow moves from the motion
    max_gain: 16.0          # the slow moves scaled by at most this
  beat_easing: 0.9          # ease: re-times the angles within each beat so the arm slows into the music's beats (its
                            # speed on a beat a tenth of its own), less where it would add a frame beyond the limits (offline)
  ease_weak_beats: true     # ease also into the weak beats of a quiet intro and ending, which the beat tracker trims
  limit_fraction: 1.0       # filter: the safety filter keeps within this fraction of the `robot:` limits (always on;
                            # e.g. 0.5 for a first run on a real arm)

# `mdlt dance` (SPEC §7, src/mdlt/dance.py, docs/robot.md): a song to a safe UR3 trajectory, video, URScript.
dance:
  device: auto              # where the model runs: auto (cuda if available), cpu, cuda
  generation: crossfade     # MDLT-T: crossfade (a window every K/2 frames, each frame a blend of two) or sliding
                            # (the paper: the last K frames for every frame; jitters); models/transformer.py
  threads: 1                # torch CPU threads while generating (frame-by-frame steps are small: more are slower); 0 = torch's default
  urscript:
    lookahead_time: 0.1     # s, servoj smoothing horizon (UR range 0.03-0.2): longer is smoother but lags more
    gain: 300               # servoj proportional gain (UR range 100-2000): lower is softer
    move_speed: 0.25        # rad/s, joint speed of the initial movej to the first pose
    move_acceleration: 0.5  # rad/s², its acceleration, and the final stopj deceleration
  video:
    fps: 30                 # video frame rate: the trajectory is sampled at the nearest frame
    quality: 7              # imageio-ffmpeg quality 0-10 (10: best, largest file)
    audio_rate: 48000       # Hz of the AAC music track
  stream:
    chunk_s: 1.0            # seconds of audio per chunk in --stream: latency grows with it; each chunk costs
                            # one run of the recipe on context_s + chunk_s of audio (~0.5 s on a 2-core CPU)
    context_s: 8.0          # seconds of past audio the live features see (tempogram window 6.4 s + margin)
    smoothing: true         # smooth live as offline (deploy.smoothing_s), each frame given out once the 4σ of frames
                            # its Gaussian reaches are generated: 4σ more latency (0.4 s); docs/robot.md

# Evaluation (SPEC §6, src/mdlt/evaluate.py): the model and the baselines scored on each fold's test tracks,
# each in two layers: `own` (as generated) and `deployed` (through `deploy:`). `mdlt evaluate` does the same by hand.
evaluate:
  generation: [crossfade, sliding]  # MDLT-T generated each way from the same checkpoint; the first is the headline
  seed: 0                   # draws of the random-dance baseline (a training track per validation track)
  nn_window: 60             # frames per retrieval window of the nearest-neighbour (audio) baseline
  clip_seconds: 2.0         # clip length of the kinetic features behind FID_k and Div_k
  bas_sigma: 3.0            # frames; tolerance of the beat alignment scores exp(-d²/(2σ²))
  beat_smoothing: 5.0       # frames; Gaussian σ on the mean angular speed before bas_music's motion beats (Bailando)
  beat_order: 10            # frames; a motion beat of bas_motion is the speed's minimum this far either side (AIST++)
  device: auto              # generation device: auto (cuda if available), cpu, cuda
  threads: 1                # torch CPU threads while generating (frame-by-frame steps are small: more are slower); 0 = torch's default

# Music the embedded generator did not make (src/mdlt/data/other_music.py): five synthesised clips that each
# trained model dances to as `mdlt dance` does (the dance section's settings), to measure how far the arm moves
# and how much the safety filter changes (src/mdlt/dance_range.py); the report shows them.
other_music:
  seconds: 22.0             # length of each clip
  sample_rate: 44100        # Hz of the written clips
  seed: 100                 # clip k is drawn from seed + k
  selection_seed: 200       # other songs of the same kinds, for choosing settings (experiments/other_music.py --selection)
  selection_songs: 2        # of each kind
  swing_seconds: 2.0        # the beat-scale swing: the motion less its centred moving mean over this long
  jobs: 0                   # worker processes over the clips while dancing; 0 = all cores

# The report (src/mdlt/report/): reports/index.md, index.html, metrics.json, headline.json, pieces.parquet, plots, a robot video.
report:
  aje_bar: 0.20             # the AJE a variant must beat the mean-pose baseline by (SPEC §6: 20 % on the embedded data)
  video_variant: transformer  # whose generated dance the video shows (first fold, first validation track)
  video_seconds: 10.0       # length of the video (from the track's start); the whole track if shorter
  video_fps: 30             # frames per second of the video (the dance is subsampled to it)

# Training (SPEC §5, src/mdlt/train/): one run per variant, fold and seed, into data/models/<variant>-<fold>-s<seed>/.
# The defaults are for the embedded synthetic set on a 2-core CPU, chosen on selection pieces
# (docs/pipeline.md); the paper's method is one command: README "The paper's configuration".
train:
  folds: [0, 1, 2]          # indices into the folds file (the paper: all, [0, 1, 2, 3, 4, 5])
  seeds: [0, 1]             # a run per seed (model initialisation, window draws, dropout): the report's std and
                            # intervals include what the seed changes; same seed, same run
  steps: 250                # optimisation steps per run (the paper: 250 000)
  eval_every: 125           # validate by generating the select (and test) tracks (the paper: every 1 000 steps)
  batch_size: 16            # windows per step (the paper: 16)
  lr: 1.0e-4                # Adam learning rate (the paper: 1e-4)
  device: auto              # auto (cuda if available), cpu, cuda, cuda:N
  threads: 1                # torch CPU threads per training run; 1: `make repro` trains one run per core at once,
                            # more steps per second in all than one run on every core (docs/pipeline.md); 0 = all cores
  val_threads: 1            # threads for validation's generation (small steps: more threads are slower)
  val_generation: crossfade # MDLT-T's generation when validating, which picks best.pt (the paper: sliding)
  start_at_pose: true       # a fresh model's output starts at the training mean pose (the paper: false)
  # Against exposure bias (src/mdlt/train/; the paper: teacher forcing, rollout_passes 1, pose_offset 0):
  rollout_passes: 3         # pose input = the model's own poses after 2 parallel rollout passes (docs/pipeline.md)
  rollout_dropout: false    # the rollout passes with the step's dropout (slower); false: without, as generation
  precision: float32        # float32 (the paper) or bfloat16: matrix products in bfloat16 (torch.autocast), weights,
                            # optimiser and loss in float32; faster where the hardware has bfloat16 (docs/pipeline.md)
  pose_offset: 0.7          # rad, one random offset per window on the pose input, as a free run drifts
  tempogram_dropout: 0.0    # share of training windows whose tempogram is replaced by a constant (0 = the paper;
                            # 0.5 measured in docs/pipeline.md: helps MDLT-T, not MDLT-M)
  velocity_weight: 100.0    # weight of the squared error of frame-to-frame changes, added to the L2 loss (0 = the
                            # paper): halves the jitter of models that follow the frame features (docs/pipeline.md)
  swing_weight:             # per variant: weight of the squared error of each window's per-joint standard deviation,
    transformer: 0.0        # added to the loss (0 = the paper): asks for the dance's amplitude where L2 alone settles
    mamba: 0.0              # on the mean of the dances the music allows; 0: no gain on selection pieces (docs/experiments.md)
  log_every: 10             # steps between logged training losses (dvclive train/loss)
  loss_smoothing: 0.9       # exponential smoothing of the logged training loss
