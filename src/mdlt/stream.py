"""Live generation: audio read in chunks as it would arrive, features and poses made frame by frame.

Frame i (centred at sample i·hop) is KNOWN once its STFT window has arrived: samples up to
i·hop + n_fft/2, 33 ms after its centre at 30 720 Hz. After each chunk the newly known frames get
features from the real recipe (`mdlt.audio.features_from_signal`) applied to a sliding buffer, the
last `context_s` seconds of audio up to what has arrived, and each new frame is generated at once
(`IncrementalGenerator`, the per-frame step of `mdlt.generate`; MDLT-T's crossfade windows are encoded
from the chunk's known audio at once, as offline from the whole piece's). Where this differs from offline
features of the whole file (the effect on the trajectory is measured by `bench/dance.py`):

* The recipe's centred windows look into the future; live they see the end of the buffer instead
  (librosa's edge padding): the HPSS median filter (hpss_kernel/2 = 15 frames ahead), the MFCC delta
  (1 frame), the tempogram (tempogram_win/2 = 192 frames ahead, 3.2 s) all use padding where offline
  they use the music still to come.
* Beat tracking runs on the buffer's onset envelope: its tempo estimate and beat grid come from the
  last `context_s` seconds only, the newest beats are decided without the next beats to confirm them,
  and librosa's normalisation of the onset envelope (by its standard deviation) and the MFCC's dB
  reference (`ref=max`) are those of the buffer, not of the whole piece.
* The file is read chunk by chunk by `mdlt.audio.read_blocks`, the offline path's reader, so the
  samples are the same as offline.

At the end of the file the remaining frames are emitted as offline does (1 + samples // hop frames),
so the trajectory has the offline length.
Latency of frame i = the time its pose is ready − the time its audio was known, on a simulated live
clock: chunk c arrives when its last sample would (c+1)·chunk_s after the start, is processed as soon
as it has arrived and the previous chunk is done, and the measured compute time is added. The recipe
runs once before the clock starts (`StreamingFeatures.warm_up`: librosa's and numba's first-call
cost, about 5 s, is paid before the music, as by a live program started ahead of it).
"""

from __future__ import annotations

import time
import warnings
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mdlt.audio import FeatureConfig, Normaliser, check_finite, features_from_signal, read_blocks
from mdlt.deploy import LiveChain
from mdlt.models import MDLTMamba, MDLTTransformer, resolve_device


@dataclass(frozen=True)
class StreamConfig:
    """Chunking of live audio; defaults match params.yaml `dance.stream`."""

    chunk_s: float = 1.0  # seconds of audio per chunk; latency grows with it, and it must exceed the compute per chunk
    context_s: float = 8.0  # seconds of past audio the features see (>= tempogram window 6.4 s + margin)
    smoothing: bool = True  # smooth as offline (deploy.smoothing_s), each frame given out once the frames its
    # Gaussian reaches (4σ) are generated: 4σ more latency

    def __post_init__(self) -> None:
        if not 0 < self.chunk_s <= 10 or not self.context_s >= 1:
            raise ValueError(f"dance.stream: chunk_s must be in (0, 10] s and context_s >= 1 s, got {self}")
        if not isinstance(self.smoothing, bool):
            raise ValueError(f"dance.stream: smoothing must be true or false, got {self.smoothing!r}")


class IncrementalGenerator:
    """One piece, frame by frame as its audio becomes known: `hear` a chunk's features, then `step` each
    of its frames; the per-frame step of `mdlt.generate.generate`, with MDLT-T's crossfade windows
    encoded from the audio heard so far as offline from the whole piece's (`MDLTTransformer.hear`)."""

    def __init__(self, model: nn.Module, device: str | torch.device = "auto") -> None:
        if not isinstance(model, (MDLTTransformer, MDLTMamba)):
            raise ValueError(f"expected an MDLT model, got {type(model).__name__}")
        self.device = resolve_device(device)
        self.model = model.to(self.device).eval()
        config = model.config
        self.prev = torch.zeros(1, config.pose_dim, device=self.device)  # the zero pose before frame 0
        self.state = model.initial_state(1, self.device)
        self.heard: deque[torch.Tensor] = deque()  # (438,) features of the heard frames not yet stepped
        self.frames = 0

    @torch.no_grad()
    def hear(self, features: np.ndarray) -> None:
        """Take the normalised features (k, 438) of the next k frames, known from now on."""
        width = self.model.config.audio_dim
        features = np.asarray(features, np.float32)
        if features.ndim != 2 or features.shape[1] != width:
            raise ValueError(f"hear: features must be (frames, {width}), got {features.shape}")
        audio = torch.as_tensor(features, device=self.device)  # (k, 438)
        self.state = self.model.hear(self.state, audio[None])
        self.heard.extend(audio)

    @torch.no_grad()
    def step(self) -> np.ndarray:
        """The pose (4,) of the next heard frame."""
        if not self.heard:
            raise ValueError("step: every heard frame is generated (hear the next frames' features first)")
        pose, self.state = self.model.step(self.heard.popleft()[None], self.prev, self.state)
        self.frames += 1
        self.prev = pose
        return pose[0].cpu().numpy()


class StreamingFeatures:
    """Raw features of the frames that become known as mono samples at fps × hop Hz are pushed."""

    def __init__(self, config: FeatureConfig, context_s: float) -> None:
        self.config = config
        self.context_frames = int(np.ceil(context_s * config.fps))
        self.buffer = np.zeros(0, np.float32)
        self.offset = 0  # song sample of buffer[0], a multiple of hop
        self.emitted = 0  # frames given out so far

    def warm_up(self) -> None:
        """Run the recipe once on a second of faint noise, its output dropped: librosa's lazy imports
        and numba's compilation (about 5 s, once per process) then happen before the music starts,
        not in the first chunk, whose frames would otherwise wait for them."""
        noise = np.random.default_rng(0).normal(0.0, 1e-3, self.config.sample_rate).astype(np.float32)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            features_from_signal(noise, self.config)

    def push(self, samples: np.ndarray, final: bool = False) -> np.ndarray:
        """(k, 438) features of the frames newly known after `samples`; at `final`, all the rest."""
        hop = self.config.hop
        self.buffer = np.concatenate([self.buffer, np.asarray(samples, np.float32)])
        total = self.offset + len(self.buffer)
        last = total // hop if final else (total - self.config.n_fft // 2) // hop
        if last < self.emitted:
            return np.zeros((0, len(self.config.columns)), np.float32)
        keep_from = max(0, self.emitted - self.context_frames) * hop  # keep context before the first new frame
        self.buffer = self.buffer[keep_from - self.offset :]
        self.offset = keep_from
        with warnings.catch_warnings():  # librosa warns about short signals at the start of a stream
            warnings.simplefilter("ignore", UserWarning)
            features = features_from_signal(self.buffer, self.config)
        first = self.offset // hop
        new = check_finite(features[self.emitted - first : last + 1 - first], f"frames {self.emitted}..{last}")
        self.emitted = last + 1
        return new


@dataclass
class StreamResult:
    poses: np.ndarray  # (T, 4) joint angles, rad: the model's own, or the live chain's final frames
    features: np.ndarray  # (T, 438) the raw live features they were generated from
    latency_s: np.ndarray  # (T,) pose ready − audio known, on the simulated live clock
    compute_s: float  # wall time spent on features and generation
    audio_s: float  # duration of the audio


def stream_dance(
    path: str | Path,
    model: nn.Module,
    normaliser: Normaliser,
    features: FeatureConfig,
    config: StreamConfig = StreamConfig(),
    device: str | torch.device = "auto",
    progress: bool = True,
    live: LiveChain | None = None,
) -> StreamResult:
    """Generate while reading `path` chunk by chunk (see the module docstring); with `live`, each pose goes
    through the deployment chain's causal steps and is given out once final (`mdlt.deploy.LiveChain`)."""
    from tqdm import tqdm

    extractor = StreamingFeatures(features, config.context_s)
    extractor.warm_up()  # before the first chunk arrives, as a live program starts before the music
    generator = IncrementalGenerator(model, device)
    poses, latency, raw = [], [], []
    clock = 0.0  # simulated live time at which the processing of the previous chunk ended
    compute = 0.0
    samples = 0
    known_delay = features.n_fft // 2

    def known_s(frame: int) -> float:  # when the frame's audio (its STFT window) has arrived
        return min(frame * features.hop + known_delay, samples) / features.sample_rate

    with tqdm(desc="streaming", unit="frame", disable=not progress, leave=False) as bar:
        for chunk, arrival, last in read_blocks(path, features, config.chunk_s):
            samples += len(chunk)
            begin = time.perf_counter()
            new = extractor.push(chunk, final=last)
            raw.append(new)
            rows = normaliser.transform(new) if len(new) else new
            start_clock = max(clock, arrival)
            generator.hear(rows)
            for _ in rows:
                # a frame is given out once it is final: at once unsmoothed, else `reach` frames later
                generated = generator.step()
                for pose in live.push(generated) if live is not None else generated[None]:
                    latency.append(start_clock + time.perf_counter() - begin - known_s(len(poses)))
                    poses.append(pose)
            spent = time.perf_counter() - begin
            compute += spent
            clock = start_clock + spent
            bar.update(len(rows))
    for pose in live.flush() if live is not None else ():  # the last `reach` frames
        latency.append(clock - known_s(len(poses)))
        poses.append(pose)
    return StreamResult(
        np.stack(poses), np.concatenate(raw), np.asarray(latency), compute, samples / features.sample_rate
    )
