"""A robot description (URDF) loaded with yourdfpy: forward kinematics and its meshes split into convex parts.

Robot descriptions come from a package that ships them (``PACKAGE:ROBOT``, e.g. the Franka Panda of
`example-robot-data`, which installs URDFs and meshes under its `cmeel.prefix/share/`), or from a
URDF path whose `package://` mesh names resolve beside it. Nothing is downloaded.

The mask renderer needs the robot as convex parts (`ved_data.robot.render`): each link geometry is
split into its connected components once, at load, and every part keeps only its convex hull's
vertices, a few dozen per part. A part that is not convex is rendered as its hull, which covers a
little more than the part (the safe side for a mask); its name is logged once.
"""

from __future__ import annotations

import functools
import importlib.metadata
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ved_data.robot.config import RobotError

logger = logging.getLogger(__name__)

# Robots a package ships: PACKAGE:ROBOT -> (distribution, path inside it relative to its share root).
PACKAGED_ROBOTS = {
    "example-robot-data:panda": ("example-robot-data", "robots/panda_description/urdf/panda.urdf"),
    "example-robot-data:ur5": ("example-robot-data", "robots/ur_description/urdf/ur5_robot.urdf"),
}
# A part whose volume is below this share of its convex hull's is reported as not convex.
CONVEX_VOLUME_SHARE = 0.99


def packaged_urdf(name: str) -> Path:
    """The URDF file of a robot a package ships (`PACKAGED_ROBOTS`), or `name` itself as a path."""
    if name not in PACKAGED_ROBOTS:
        path = Path(name)
        if not path.is_file():
            raise RobotError(f"{name}: no such URDF file, and not one of the packaged robots ({', '.join(PACKAGED_ROBOTS)})")
        return path
    distribution, inside = PACKAGED_ROBOTS[name]
    try:
        files = importlib.metadata.distribution(distribution).files or []
    except importlib.metadata.PackageNotFoundError as error:
        raise RobotError(f"robot {name!r} needs the {distribution!r} package (pip install {distribution})") from error
    for file in files:
        if str(file).endswith(inside):
            return Path(file.locate()).resolve()
    raise RobotError(f"robot {name!r}: {inside} is not in the installed {distribution!r} package")


def _package_resolver(urdf_path: Path):
    """yourdfpy filename handler: `package://NAME/rest` → the folder named NAME above the URDF, + rest."""
    roots = list(urdf_path.parents)

    def resolve(fname: str) -> str:
        if not fname.startswith("package://"):
            return str((urdf_path.parent / fname).resolve()) if not Path(fname).is_absolute() else fname
        package, _, rest = fname[len("package://"):].partition("/")
        for root in roots:
            if root.name == package:
                return str(root / rest)
            if (root / package).is_dir():
                return str(root / package / rest)
        return fname

    return resolve


@dataclass(frozen=True)
class ConvexPart:
    """One convex piece of a link's geometry: its scene-graph node and hull vertices in the node's frame."""

    node: str
    vertices: np.ndarray  # (V, 3) float64
    convex: bool


class RobotModel:
    """A URDF robot: joint names, forward kinematics, and its geometry as convex parts.

    Args:
        urdf: a `.urdf` path or a packaged robot name (`PACKAGED_ROBOTS`).
        geometry: ``collision`` (coarse, convex, fast: what masks are rendered from) or ``visual``.
    """

    def __init__(self, urdf: str | Path, geometry: str = "collision"):
        import yourdfpy

        if geometry not in ("collision", "visual"):
            raise RobotError(f"robot geometry must be 'collision' or 'visual', got {geometry!r}")
        self.path = packaged_urdf(str(urdf))
        self.geometry = geometry
        visual = geometry == "visual"
        try:
            self.urdf = yourdfpy.URDF.load(
                str(self.path), filename_handler=_package_resolver(self.path),
                build_scene_graph=visual, load_meshes=visual,
                build_collision_scene_graph=not visual, load_collision_meshes=not visual,
            )
        except Exception as error:  # yourdfpy raises many kinds on a broken file; name the file once
            raise RobotError(f"{self.path}: cannot load URDF ({error})") from error
        self.scene = self.urdf.scene if visual else self.urdf.collision_scene
        if self.scene is None or not self.scene.geometry:
            raise RobotError(f"{self.path}: no {geometry} geometry to render")
        self.joint_names: tuple[str, ...] = tuple(self.urdf.actuated_joint_names)
        self.meshes = {node: self.scene.geometry[self.scene.graph[node][1]] for node in self.scene.graph.nodes_geometry}

    @functools.cached_property
    def parts(self) -> tuple[ConvexPart, ...]:
        """The geometry's convex parts (computed on first use: splitting visual meshes takes seconds)."""
        parts = []
        for node in self.scene.graph.nodes_geometry:
            mesh = self.scene.geometry[self.scene.graph[node][1]]
            for piece in mesh.split(only_watertight=False) or [mesh]:
                if len(piece.vertices) < 4:
                    continue  # a stray triangle or edge has no area worth rendering
                hull = piece.convex_hull
                convex = bool(piece.is_watertight and piece.volume >= CONVEX_VOLUME_SHARE * hull.volume)
                if not convex:
                    logger.info("%s: a part of %s is not convex; its mask is rendered as its convex hull", self.path.name, node)
                parts.append(ConvexPart(node, np.asarray(hull.vertices, dtype=np.float64), convex))
        return tuple(parts)

    def check_joints(self, joints: np.ndarray) -> np.ndarray:
        q = np.asarray(joints, dtype=np.float64).reshape(-1)
        if len(q) != len(self.joint_names):
            raise RobotError(f"{self.path.name}: {len(self.joint_names)} joint positions needed "
                             f"({', '.join(self.joint_names)}), got {len(q)}")
        if not np.isfinite(q).all():
            raise RobotError(f"{self.path.name}: joint positions contain NaN or inf: {q.tolist()}")
        return q

    def set_joints(self, joints: np.ndarray) -> None:
        """Pose the robot: yourdfpy's forward kinematics of every joint (mimic joints follow)."""
        self.urdf.update_cfg(self.check_joints(joints))

    def link_pose(self, link: str, base_link: str | None = None) -> np.ndarray:
        """(4, 4) pose of `link` in `base_link` (default: the URDF's root) at the current joints."""
        graph = self.scene.graph
        if link not in graph.nodes:
            raise RobotError(f"{self.path.name}: no link named {link!r}")
        return np.asarray(graph.get(frame_to=link, frame_from=base_link)[0], dtype=np.float64)

    def node_poses(self, base_link: str | None = None) -> dict[str, np.ndarray]:
        """(4, 4) pose in `base_link` of every geometry node at the current joints."""
        graph = self.scene.graph
        return {node: np.asarray(graph.get(frame_to=node, frame_from=base_link)[0]) for node in graph.nodes_geometry}

