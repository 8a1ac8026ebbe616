"""The one configuration loader of the product.

Typed defaults live in the dataclasses below. ``capture.toml`` overrides them
(one TOML table per section), and the CLI overrides both with
``--set section.key=value``; the CLI's flags that set a config value are such
overrides too. Unknown sections or keys, values of the wrong type, and choices
outside a ``Literal`` field's list are input errors that name where they came from.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import typing
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from hps_core.errors import InputError

# The choices of the enum-like fields. The loader refuses any other value; a library
# module that keeps its own registry of these names (tests check that they agree):
BodyModelName = Literal["anny", "smpl", "capsule"]  # hps_core.body.BODY_MODELS
BvhSkeleton = Literal["auto", "cmu", "xsens"]  # auto, and hps_core.imu.retarget.BVH_JOINT_MAPS
CalibrationModel = Literal["OPENCV", "FULL_OPENCV", "PINHOLE"]  # hps_core.calibration.checkerboard
ExtractorName = Literal["sift", "superpoint", "disk", "aliked"]  # hps_core.localization.features.EXTRACTORS
MatcherName = Literal["mutual_ratio", "lightglue"]  # hps_core.localization.matching.MATCHERS
RetrievalName = Literal["vlad", "netvlad"]  # hps_core.localization.retrieval.RETRIEVALS
MatchPrecision = Literal["auto", "float32", "bfloat16"]  # hps_core.localization.matching.match_dtype
MatchSearch = Literal["exact", "ivf"]  # hps_core.localization.localizer.Localizer
FitAlgorithm = Literal["main", "modified"]  # hps_core.stages.fit.ALGORITHMS
FitSchedule = Literal["sequential", "batched"]  # hps_core.stages.fit.run_fit
ContactNorm = Literal["l2", "squared"]  # hps_core.fusion.energies.NORMS
RotationSmoothing = Literal["relative", "absolute"]  # hps_core.fusion.energies.smoothness


@dataclass
class CaptureSection:
    """What was recorded."""

    fps: float = 30.0  # video frame rate: the master clock
    subject: str = ""


@dataclass
class InputsSection:
    """Where the inputs are, relative to the capture folder. Empty means: look for
    the conventional names (see ``hps_core.capture.INPUT_PATTERNS``)."""

    scan: str = ""
    mesh: str = ""
    database: str = ""
    imu: str = ""
    headcam: str = ""
    calibration: str = ""


@dataclass
class BodySection:
    """Which body model, and its shape."""

    model: BodyModelName = "anny"  # anny | smpl | capsule (the procedural test body)
    smpl_file: str = ""  # the user's own SMPL .pkl/.npz (never shipped)
    vertex_sets: str = ""  # a vertex-set JSON that replaces the shipped defaults
    # Anny phenotype, each in [0, 1].
    gender: float = 0.5
    age: float = 0.5
    muscle: float = 0.5
    weight: float = 0.5
    height: float = 0.5
    proportions: float = 0.5
    # SMPL shape coefficients.
    betas: list[float] = field(default_factory=list)


@dataclass
class ImuSection:
    """Reading, retargeting and labelling the IMU recording (``hps imu``)."""

    bvh_skeleton: BvhSkeleton = "auto"  # auto | cmu | xsens: the joint naming of a BVH
    contact_height: float = 0.03  # m above the lowest sole point that still counts as contact
    contact_speed: float = 0.25  # m/s a contact set may move and still count as contact
    sit_delta1: float = 0.66  # sitting: heel-pelvis distance below this fraction of standing
    sit_delta2: float = 0.001  # sitting: pelvis moves less than this (m per video frame)
    smooth_frames: int = 5  # median filter over the labels


@dataclass
class SyncSection:
    """Clap synchronization of the head-camera video and the IMU (``hps sync``)."""

    min_separation_s: float = 1.0  # claps closer than this are one clap
    imu_frame: int = -1  # the IMU frame of the clap, to override detection (-1: detect)
    video_time: float = -1.0  # the video time of the clap in seconds, to override detection (-1: detect)
    # The IMU clock's expected drift against the video (ms an hour): the whole drift when one
    # clap pair is found, the prior's centre when several are (the HPS paper measured 87).
    drift_ms_per_hour: float = 87.0


@dataclass
class CalibrateSection:
    """Checkerboard calibration of the head camera (``hps calibrate CAPTURE``)."""

    board: str = "9x6"  # inner corners, COLSxROWS
    square_m: float = 0.04  # side of one square; it scales only the board poses, never the intrinsics
    model: CalibrationModel = "OPENCV"  # OPENCV (k3 = 0, as the paper) | FULL_OPENCV | PINHOLE
    fix_aspect_ratio: bool = False  # solve with fx = fy
    zero_tangent: bool = False  # solve with p1 = p2 = 0
    max_views: int = 30  # video: views kept for the solve
    min_views: int = 5  # fewer views than this after rejection is an error
    stride: int = 0  # video: detect on every stride-th frame (0: about video_candidates frames in all)
    video_candidates: int = 300  # video: frames sampled when stride is 0
    detect_max_side: int = 800  # video: detect on a copy this size at most, refine at full resolution
    # Half-size of the sub-pixel window, in pixels (0: window_fraction of the corner spacing, 3..11).
    # OpenCV's sample uses 11 always; on a board with a thin white margin (OpenCV's own left02.jpg)
    # that window reaches the board's outer edge and drags the outer corners by up to 6 px.
    subpix_window: int = 0
    window_fraction: float = 0.3  # the sub-pixel half-window as a fraction of the corner spacing
    subpix_eps: float = 1e-4  # px: refinement stops when a corner moves less than this
    min_corner_fraction: float = 0.75  # a view keeps at least this share of its corners, or is rejected
    reject_factor: float = 3.0  # a view whose RMS is above max(reject_factor x median, reject_floor_px)
    reject_floor_px: float = 1.0  # is dropped, worst first, and the camera solved again
    blur_factor: float = 1.5  # video: a frame whose edges are this much blurrier than the median,
    blur_floor_px: float = 1.5  # and blurrier than this (edge sigma in px), is skipped
    duplicate_fraction: float = 0.02  # video: boards closer than this share of the diagonal are duplicates


@dataclass
class MapSection:
    """The localization database (``hps map``)."""

    # local features (hps_core.localization.features.EXTRACTORS): sift, or a learned one whose
    # weights file is read from weights_dir (hps_core.localization.weights)
    extractor: ExtractorName = "sift"
    weights_dir: str = ""  # learned weights: this folder, else $HPS_WEIGHTS_DIR, else ~/.cache/hps/weights
    max_keypoints: int = 4096  # per database image (scan mode)
    # colmap and sfm modes: per photo. Only the keypoints that end in a track enter the
    # database; with 4,096 the 29 Lund photos broke into pieces at their one turn.
    model_max_keypoints: int = 8192
    sift_contrast: float = 0.02  # SIFT contrast threshold (OpenCV's default is 0.04)
    # global descriptors for retrieval: vlad (of the local features, its codebook trained on the
    # database) or netvlad (of the image; Pitts30K_struct.mat from weights_dir)
    retrieval: RetrievalName = "vlad"
    codebook_size: int = 64  # VLAD words for retrieval
    fisheye_fov_deg: float = 110.0  # field of view of the perspective camera fisheye photos are undistorted onto
    point_size_m: float = 0.015  # splat width of a scan point: about 1.5x the scan spacing closes the lattice gaps
    depth_tolerance: float = 0.03  # a keypoint whose 3x3 depths spread more than this fraction is on an edge
    matcher: MatcherName = (
        "mutual_ratio"  # colmap/sfm modes: mutual_ratio | lightglue (hps_core.localization.matching.MATCHERS)
    )
    ratio: float = 0.8  # Lowe's ratio test (colmap and sfm modes)
    exhaustive_below: int = 60  # colmap/sfm: match every pair below this many images, else by retrieval
    sfm_pairs: int = 20  # colmap/sfm: retrieval neighbours matched per image
    threads: int = 2  # pycolmap threads
    # sfm mode: incremental SfM runs sfm_seeds times COLMAP's way (focal length free) and as
    # many with the focal length fixed at EXIF's and at each of these times the photos'
    # longer side, and global SfM (GLOMAP) once at each of those focal lengths (sfm_global);
    # the model whose poses the other runs confirm and the verified matches explain is kept
    # (stages.mapping._sfm_model).
    sfm_focal_factors: list[float] = field(default_factory=lambda: [0.6, 0.8, 1.0, 1.2])
    sfm_seeds: int = 2
    sfm_global: bool = True


@dataclass
class LocalizeSection:
    """Head-camera self-localization against the database (``hps localize``)."""

    max_side: int = 1024  # frames are shrunk to this longer side before feature extraction
    max_keypoints: int = 4096
    top_k: int = 40  # database images retrieved per frame (as in the paper)
    # The local features are the database's (it records its extractor); naming another here is an error.
    extractor: Literal[ExtractorName, ""] = ""
    retrieval: Literal[RetrievalName, ""] = ""  # the same: the database's (it records its retrieval)
    weights_dir: str = ""  # learned weights: this folder, else $HPS_WEIGHTS_DIR, else ~/.cache/hps/weights
    matcher: MatcherName = "mutual_ratio"  # mutual_ratio | lightglue (hps_core.localization.matching.MATCHERS)
    match_precision: MatchPrecision = "auto"  # auto (bfloat16 where the CPU has it natively) | float32 | bfloat16
    # ivf: one approximate search over the database (faiss inverted file,
    # hps_core.localization.matching.DatabaseIndex; exact below its MIN_ROWS descriptors);
    # exact: one product per retrieved image
    search: MatchSearch = "ivf"
    ivf_probes: int = 8  # ivf: inverted lists visited per descriptor
    ivf_neighbours: int = 16  # ivf: nearest rows found per descriptor, over all retrieved images
    ratio: float = 0.8  # Lowe's ratio test
    max_error_px: float = 12.0  # RANSAC inlier threshold, in pixels of a 1024-pixel-wide frame (scaled)
    # RANSAC runs this many times the trials its confidence needs (COLMAP's
    # dyn_num_trials_multiplier; COLMAP's default is 3)
    ransac_trials_factor: float = 1.0
    min_inliers: int = 30  # fewer PnP inliers: the frame is not localized (null)
    min_inlier_ratio: float = 0.0  # also reject below this share of inliers among the matches (0: off)
    min_inlier_cells: int = 3  # also reject when the inliers lie in fewer of a 4x4 grid's cells
    # co-visibility: also reject unless this many database photos each hold 3 of the inliers (0: off)
    min_support_views: int = 0
    # agreement with retrieval: also reject unless this share of the 5 best-retrieved photos each
    # hold 3 of the inliers (0: off)
    min_retrieval_agreement: float = 0.0
    # ambiguity: also reject when the matches outside the inliers give a second pose elsewhere (over
    # 5 degrees or 2 % of the scene away) with at least this share of the inliers (0: off; +1 RANSAC)
    max_ambiguity: float = 0.0
    # tracking between keyframes (hps_core.localization.tracking): after each fully localized
    # keyframe, this many frames follow its inliers by optical flow (0: off, every frame in full)
    track: int = 0
    # the temporal check (hps_core.localization.temporal): a pose that disagrees with most of the
    # localized frames within this many seconds is rejected (0: off)
    temporal_window_s: float = 2.0
    frame_rate: float = 0.0  # --images named by frame number: their rate, for the temporal check (0: no check)
    every: int = 1  # localize every Nth frame
    first: int = 0  # first frame
    last: int = -1  # last frame (-1: to the end)
    workers: int = 1  # parallel processes
    fov_deg: float = 0.0  # perspective camera the frames are undistorted onto (0: same focal length, same size)
    # Ray (hps localize --ray; hps_core.cluster): "" off; "local" a Ray of this machine's
    # CPUs for the run; "auto", HOST:PORT or ray://HOST:PORT a running cluster
    ray: str = ""
    ray_chunk: int = 256  # consecutive frames per task of a Localizer actor
    ray_actors: int = 0  # Localizer actors (0, and at most: one per ray_cpus_per_actor CPUs of the cluster)
    ray_cpus_per_actor: int = 1  # CPUs (and threads) of each Localizer actor


@dataclass
class FitSection:
    """The joint optimization (``hps fit``): filter, initialization, windows of Adam."""

    # main (the paper's: the two feet in contact) | modified (the supplementary's: heels, toes
    # and hips in contact, + interpenetration)
    algorithm: FitAlgorithm = "modified"
    window: int = 100  # frames per window; consecutive windows share one frame
    # batched: every window on its own, on `workers` processes at once, the seams cross-faded
    # over `overlap` frames (real time on 2 cores); sequential: the paper's, each window tied
    # to the previous one's result, one at a time.
    schedule: FitSchedule = "batched"
    overlap: int = 10  # batched: frames that consecutive windows share
    workers: int = 0  # batched: processes (0: one per core)
    steps: int = 100  # Adam steps per window (100 to 2000; the step sizes decay over them)
    lr_pose: float = 0.01  # Adam step size of the joint axis-angles (rad)
    lr_trans: float = 0.01  # Adam step size of the translation (m)
    lr_final: float = 0.1  # the step sizes shrink geometrically to this share of themselves by the last step
    seed: int = 0  # the random face samples and depths of the interpenetration term
    # torch threads of the optimization (0: torch's default, every core). A window's tensors
    # are small, so more threads mostly wait on each other, and far worse when another
    # process holds a core (scripts/bench_fit_threads.py).
    threads: int = 1
    # Algorithm 1 (supplementary), on the filled track: a frame pair where the camera is
    # faster than eta times the IMU, or than eps, each plus 5 sigma of the speed noise that the
    # localization noise measured from the data gives, loses its kept frame, until none is.
    filter_eta: float = 1.5  # ratio
    filter_eps: float = 4.0  # m/s
    # A run of localizations that steps away from the IMU's track and back is rejected when
    # not longer than this (a longer one is taken as right): wrong snaps last seconds.
    filter_max_run_s: float = 10.0
    mount_segment_s: float = 5.0  # the camera mount is fitted with a free IMU alignment per segment this long
    # Energy weights.
    w_self: float = 1.0
    w_self_rot: float = 0.5  # orientation relative to position inside E_self (per rad vs per m)
    self_delta_m: float = 0.05  # Huber knee of E_self's position residual
    # E_contact and E_slide: the paper's L2 norm of each vertex's distance, or its square
    # (which pulls 1/(2·distance) times as hard, so 100 times weaker at 5 mm; its weights were
    # 30 and 300).
    contact_norm: ContactNorm = "l2"
    contact_eps_m: float = 1e-3  # the L2 norm is rounded off below this (m), so that its gradient vanishes at 0
    w_contact: float = 3.0
    w_slide: float = 30.0
    w_prior: float = 20.0
    w_smooth: float = 3.0
    w_smooth_rot: float = 10.0  # orientation relative to translation inside E_sm
    # E_sm's global orientation: relative (its frame-to-frame turn against the IMU's) or
    # absolute (eq. 6 as the paper states it: against the IMU's, turned into the scene, frame by frame).
    smooth_rot_form: RotationSmoothing = "relative"
    # Beyond the paper: second differences of the translation follow the IMU's (0, the default: the paper's E_sm).
    w_smooth_accel: float = 0.0
    # Beyond the paper: the suit's pose is smoothed in time (a quadratic Savitzky-Golay filter of
    # this many frames, odd; 0: as recorded) before the fit starts from it and holds the body to it.
    pose_smooth_window: int = 7
    w_int: float = 5.0
    w_tie: float = 100.0  # the first frame of a window to the last frame of the previous one
    max_set_vertices: int = 64  # contact terms: an even spread of at most this many vertices per set (0: all)
    contact_refresh: int = 10  # steps between lookups of the nearest scene points of the contact vertices
    int_faces: int = 256  # interpenetration: faces sampled per step (of all faces)
    int_depth_m: float = 0.1  # interpenetration: points at a random depth in [0, this] inside the body
    occ_voxel: float = 0.02  # occupancy grid of the scene (m)
    cp_voxel: float = 0.04  # nearest-surface grid of the scene (m)


@dataclass
class RgbdSection:
    """The RGB-D ground truth (``hps gt``): background subtraction, clustering, registration
    of the depth cameras to the scan (point-to-plane ICP), all in metres."""

    tolerance_m: float = 0.03  # a pixel is foreground when nearer than the empty scene by more than this
    cluster_eps_m: float = 0.12  # DBSCAN's neighbourhood radius; only the largest cluster is kept
    min_samples: int = 30  # DBSCAN: points within eps that make a core point
    cluster_voxel_m: float = 0.03  # DBSCAN runs on the means of voxels this size, weighted by points (0: every point)
    icp_voxel_m: float = 0.01  # the empty-scene depth and the scan are downsampled to this for ICP
    icp_distances_m: list[float] = field(default_factory=lambda: [0.25, 0.1, 0.05, 0.02])  # stage 2, coarse to fine
    final_icp_distances_m: list[float] = field(default_factory=lambda: [0.1, 0.05, 0.02, 0.01])  # after corrections
    icp_iterations: int = 30  # the most ICP iterations per distance
    min_fitness: float = 0.5  # final share of empty-scene points within the last distance of the scan, or it failed
    threads: int = 1  # ICP and DBSCAN threads


@dataclass
class Config:
    capture: CaptureSection = field(default_factory=CaptureSection)
    inputs: InputsSection = field(default_factory=InputsSection)
    body: BodySection = field(default_factory=BodySection)
    imu: ImuSection = field(default_factory=ImuSection)
    sync: SyncSection = field(default_factory=SyncSection)
    calibrate: CalibrateSection = field(default_factory=CalibrateSection)
    map: MapSection = field(default_factory=MapSection)
    localize: LocalizeSection = field(default_factory=LocalizeSection)
    fit: FitSection = field(default_factory=FitSection)
    rgbd: RgbdSection = field(default_factory=RgbdSection)

    def section(self, name: str) -> Any:
        return getattr(self, name)

    def digest(self, *sections: str) -> str:
        """A stable hash of the named sections (all when none are named), used to
        decide whether a stage's output is still up to date."""
        names = sections or [f.name for f in dataclasses.fields(self)]
        payload = {n: dataclasses.asdict(getattr(self, n)) for n in names}
        blob = json.dumps(payload, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise InputError(where, f"expected a number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise InputError(where, f"expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise InputError(where, f"expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise InputError(where, f"expected a string, got {value!r}")
        return value
    if origin is Literal:
        choices = typing.get_args(annotation)
        if value not in choices:
            raise InputError(where, f"expected one of {', '.join(map(str, choices))}, got {value!r}")
        return value
    if origin is list:
        (item,) = typing.get_args(annotation)
        if not isinstance(value, list):
            raise InputError(where, f"expected a list, got {value!r}")
        return [_coerce(v, item, where) for v in value]
    raise TypeError(f"unsupported config type {annotation!r}")  # a bug in this module


def _apply(config: Config, section: str, key: str, value: Any, where: str) -> None:
    sections = {f.name: f for f in dataclasses.fields(config)}
    if section not in sections:
        raise InputError(where, f"unknown config section [{section}] (known: {', '.join(sections)})")
    target = getattr(config, section)
    hints = typing.get_type_hints(type(target))
    if key not in hints:
        raise InputError(where, f"unknown key {section}.{key} (known: {', '.join(hints)})")
    setattr(target, key, _coerce(value, hints[key], where))


def _parse_override(text: str) -> tuple[str, str, Any]:
    where = f"--set {text}"
    if "=" not in text:
        raise InputError(where, "expected section.key=value")
    dotted, raw = text.split("=", 1)
    if dotted.count(".") != 1:
        raise InputError(where, "expected section.key=value")
    section, key = (s.strip() for s in dotted.split("."))
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: read it as a string
    return section, key, value


def load_config(capture_toml: Path | None = None, overrides: Iterable[str] = ()) -> Config:
    """Defaults, then ``capture_toml`` (if given and present), then ``overrides``."""
    config = Config()
    if capture_toml is not None and Path(capture_toml).exists():
        try:
            data = tomllib.loads(Path(capture_toml).read_text(encoding="utf-8"))
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise InputError(capture_toml, f"not valid TOML: {exc}") from None
        for section, table in data.items():
            if not isinstance(table, dict):
                raise InputError(capture_toml, f"{section!r} must be a [table]")
            for key, value in table.items():
                _apply(config, section, key, value, f"{capture_toml}: {section}.{key}")
    for text in overrides:
        section, key, value = _parse_override(text)
        _apply(config, section, key, value, f"--set {text}")
    return config
