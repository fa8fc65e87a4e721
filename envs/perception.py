"""Perception of the container: RGB-D camera -> instances -> box centres -> occupied slots.

The paper's pipeline (Sec. II-A; docs/design.md, section 6): an RGB-D sensor above the workspace,
instance segmentation (Detic in the paper) giving each object's region and category, a
bounding box from the region and its centre, free slots where no centre lies, and the
C-pattern of a free slot from what borders its sides. In simulation the renderer's
segmentation mask stands in for Detic behind :class:`Segmenter`, which a real segmenter
implements by returning the same :class:`Instance` records from an RGB-D frame.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from sb3_toss.patterns import CPattern, classify_slot

from .scene import SHELF_HEIGHT, WALL_HEIGHT, World
from .toss import Q_PICK

BOX = "box"
CONTAINER = "container"
ROBOT = "robot"


@dataclass(frozen=True)
class Camera:
    """A pinhole RGB-D camera: pose, image size and field of view.

    :param eye: camera position (world, m)
    :param target: point it looks at
    :param up: world direction that appears upwards in the image
    :param width: image width (px)
    :param height: image height (px)
    :param fov: vertical field of view (deg), as PyBullet takes it
    :param near: near clipping plane (m)
    :param far: far clipping plane (m)
    """

    eye: tuple[float, float, float]
    target: tuple[float, float, float]
    up: tuple[float, float, float] = (1.0, 0.0, 0.0)
    width: int = 256
    height: int = 192
    fov: float = 60.0
    near: float = 0.05
    far: float = 5.0

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Forward, right and image-up unit vectors in the world frame."""
        f = np.asarray(self.target, dtype=float) - np.asarray(self.eye, dtype=float)
        f /= np.linalg.norm(f)
        s = np.cross(f, np.asarray(self.up, dtype=float))
        s /= np.linalg.norm(s)
        return f, s, np.cross(s, f)

    @property
    def intrinsics(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` in pixels (square pixels, principal point at the centre)."""
        fy = 0.5 * self.height / math.tan(math.radians(self.fov) / 2)
        return fy, fy, 0.5 * self.width, 0.5 * self.height

    def deproject(self, depth: np.ndarray, pixels: np.ndarray | None = None) -> np.ndarray:
        """World points of pixels from metric depth (distance along the optical axis).

        :param depth: ``H x W`` metric depth (m)
        :param pixels: ``(n, 2)`` array of ``(row, col)``; all pixels when None
        :return: ``(n, 3)`` world points (or ``H x W x 3`` for all pixels)
        """
        fx, fy, cx, cy = self.intrinsics
        f, s, u = self.axes
        if pixels is None:
            rows, cols = np.mgrid[0 : self.height, 0 : self.width]
            z = depth
        else:
            rows, cols = pixels[:, 0], pixels[:, 1]
            z = depth[rows, cols]
        # Pixel centres; image rows run downwards, against the camera's up axis.
        x = (cols + 0.5 - cx) / fx
        y = (cy - (rows + 0.5)) / fy
        ray = f + x[..., None] * s + y[..., None] * u
        return np.asarray(self.eye) + z[..., None] * ray


def overhead_camera(world: World, width: int = 256, height: int = 192, fov: float = 60.0) -> Camera:
    """A camera straight above the container, far enough to see all of it and its walls.

    Image up is world +x (away from the arm), so the grid's rows run up the image.
    """
    grid = world.grid
    (x0, y0), (sx, sy) = grid.inner_min, grid.inner_size
    half_v = math.tan(math.radians(fov) / 2)
    half_h = half_v * width / height
    margin = 0.06
    distance = max((sx / 2 + margin) / half_v, (sy / 2 + margin) / half_h)
    cx, cy = x0 + sx / 2, y0 + sy / 2
    top = SHELF_HEIGHT + max(world.obj.height, WALL_HEIGHT)
    return Camera(
        eye=(cx, cy, top + distance),
        target=(cx, cy, SHELF_HEIGHT),
        up=(1.0, 0.0, 0.0),
        width=width,
        height=height,
        fov=fov,
    )


@dataclass(frozen=True)
class Frame:
    """One RGB-D image and, from a simulated camera, the renderer's body-id mask."""

    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray | None = None


@dataclass(frozen=True)
class Instance:
    """One segmented object: its pixel region and category.

    :param mask: ``H x W`` bool region
    :param category: category name (``"box"`` for the objects arranged)
    :param score: detection confidence in [0, 1]
    """

    mask: np.ndarray
    category: str
    score: float = 1.0

    @property
    def bbox(self) -> tuple[int, int, int, int]:
        """Pixel bounding box ``(row_min, col_min, row_max, col_max)``, inclusive."""
        rows, cols = np.nonzero(self.mask)
        return int(rows.min()), int(cols.min()), int(rows.max()), int(cols.max())


class Segmenter(ABC):
    """Instance segmentation of an RGB-D frame (Detic in the paper)."""

    @abstractmethod
    def segment(self, rgb: np.ndarray, depth: np.ndarray) -> list[Instance]:
        """Instances (region + category) found in one frame."""


class RendererSegmenter(Segmenter):
    """The simulator's ground-truth segmentation standing in for a learned segmenter.

    The renderer's body-id mask of the frame last captured by ``camera`` is split into one
    instance per body; ``categories`` names each body's category (bodies not in it are
    background and yield no instance).

    :param camera: the :class:`SimCamera` whose frames are segmented
    :param categories: body id -> category
    :param min_pixels: smallest region kept (a sliver at the image edge is not an object)
    """

    def __init__(self, camera: SimCamera, categories: dict[int, str], min_pixels: int = 4):
        self.camera = camera
        self.categories = dict(categories)
        self.min_pixels = min_pixels

    def segment(self, rgb: np.ndarray, depth: np.ndarray) -> list[Instance]:
        frame = self.camera.last_frame
        if frame is None or frame.segmentation is None or frame.rgb is not rgb:
            raise ValueError("RendererSegmenter segments only the frame its camera captured last")
        seg = frame.segmentation
        instances = []
        for body in np.unique(seg):
            category = self.categories.get(int(body))
            if category is None:
                continue
            mask = seg == body
            if int(mask.sum()) >= self.min_pixels:
                instances.append(Instance(mask, category))
        return instances


class SimCamera:
    """A :class:`Camera` rendered in a world's physics client."""

    def __init__(self, world: World, camera: Camera | None = None) -> None:
        self.world = world
        self.spec = camera or overhead_camera(world)
        self.last_frame: Frame | None = None

    def capture(self) -> Frame:
        c = self.spec
        rgb, depth, seg = self.world.sim.camera(
            c.eye, c.target, c.width, c.height, fov=c.fov, near=c.near, far=c.far, up=c.up
        )
        self.last_frame = Frame(rgb, depth, seg)
        return self.last_frame


def world_categories(world: World) -> dict[int, str]:
    """Category of each body of a world that a segmenter should report."""
    cats = {b: BOX for b in world.pool}
    cats.update({w: CONTAINER for w in world.wall_ids})
    for body in world.arm.bodies:
        cats[body] = ROBOT
    return cats


@dataclass(frozen=True)
class Detection:
    """A box seen by the camera.

    :param centre: world (x, y) of the centre of its top face's bounding box (m)
    :param top: height of its top face (m)
    :param slot: the grid slot containing the centre, None outside the container
    :param bbox: pixel bounding box of its region
    """

    centre: np.ndarray
    top: float
    slot: tuple[int, int] | None
    bbox: tuple[int, int, int, int]


@dataclass(frozen=True)
class SceneEstimate:
    """What perception concluded about the container.

    :param occupancy: rows x cols bool, a slot is occupied when a box centre lies in it
    :param detections: every box seen
    """

    occupancy: np.ndarray
    detections: list[Detection] = field(default_factory=list)

    @property
    def free_slots(self) -> list[tuple[int, int]]:
        return [(int(r), int(c)) for r, c in zip(*np.nonzero(~self.occupancy), strict=True)]

    def cpattern(self, slot: tuple[int, int]) -> CPattern:
        """C-pattern of a free slot from the perceived occupancy."""
        return classify_slot(self.occupancy, *slot)

    def cpatterns(self) -> dict[tuple[int, int], CPattern]:
        return {slot: self.cpattern(slot) for slot in self.free_slots}


class Perception:
    """Camera + segmenter + geometry: the container's occupancy from one RGB-D frame.

    :param world: the simulated world (its grid says where the slots are)
    :param segmenter: instance segmentation; the renderer's mask by default
    :param camera: camera placement; straight above the container by default
    :param top_band: depth band (m) below the highest point of a region taken as its top
        face: the bounding box of the top face gives the centre, unbiased by the visible
        sides of a box seen off-axis
    """

    def __init__(
        self,
        world: World,
        segmenter: Segmenter | None = None,
        camera: Camera | None = None,
        top_band: float = 0.01,
    ) -> None:
        self.world = world
        self.camera = SimCamera(world, camera)
        self.segmenter = segmenter or RendererSegmenter(self.camera, world_categories(world))
        self.top_band = top_band

    def detect(self, frame: Frame) -> list[Detection]:
        grid = self.world.grid
        detections = []
        for inst in self.segmenter.segment(frame.rgb, frame.depth):
            if inst.category != BOX:
                continue
            pixels = np.argwhere(inst.mask)
            points = self.camera.spec.deproject(frame.depth, pixels)
            top = float(points[:, 2].max())
            face = points[points[:, 2] > top - self.top_band]
            lo, hi = face[:, :2].min(axis=0), face[:, :2].max(axis=0)
            centre = 0.5 * (lo + hi)
            detections.append(Detection(centre, top, grid.slot_of(centre), inst.bbox))
        return detections

    def perceive(self, park_arm: bool = True) -> SceneEstimate:
        """Capture a frame and estimate which slots hold a box.

        :param park_arm: first move the arm to its pick pose, out of the camera's view, as
            the robot does before it looks (an arm over the container hides boxes)
        """
        if park_arm:
            self.world.arm.reset(Q_PICK)
        frame = self.camera.capture()
        detections = self.detect(frame)
        grid = self.world.grid
        occ = np.zeros((grid.rows, grid.cols), dtype=bool)
        for det in detections:
            # A box lying on top of others is not in a slot: only boxes standing on the shelf
            # (top no higher than a box standing upright, with slack) fill one.
            if det.slot is not None and det.top < SHELF_HEIGHT + self.world.obj.height + 0.02:
                occ[det.slot] = True
        return SceneEstimate(occ, detections)
