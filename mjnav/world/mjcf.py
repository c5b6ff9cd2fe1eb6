"""The maze-to-MJCF compiler.

One model serves every maze of a grid shape: each grid cell owns a wall box, raised into place
where the maze has a wall and sunk under the floor where it has none, so the random-map stage
swaps mazes with a few array writes instead of a recompile and a new GL context.  The model holds:

* a floor plane and a sky (a flat emissive ceiling above the walls, hidden from the top-down view),
* a wall box per cell, each with its own material slot (one material per texture of the pool),
* a goal and ``max_apples`` apples that the cameras see but nothing collides with,
* the agent: a sphere on slide-x / slide-y / hinge-z joints driven by velocity servos along its
  own heading, so walls stop it through real contacts, with an egocentric camera ``eye`` at eye
  height and a fixed orthographic top-down camera ``top`` for videos,
* a ``<statistic>`` whose center and extent frame the whole maze, so free cameras (MuJoCo's
  simulate, dm_control.viewer, Shimmy's renderers) open on an overview.

Mazes of up to :data:`MAX_MAZE_SIDE` cells a side compile; larger ones are refused with a
ValueError before MuJoCo is called.

Visuals are chosen for software GL, each measured on llvmpipe at 84x84: no shadows and no
multisampling (12x), 32x32 2d textures rather than cube maps (+20%), a ceiling box rather than a
skybox (+5%), and the headlight as the only light (+25%).
"""

from __future__ import annotations

import dataclasses

from mjnav._gl import require_backend

require_backend()  # MuJoCo reads MUJOCO_GL when imported; a bad value is named here first.

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from mjnav.world import textures
from mjnav.world.geometry import GEOMETRY, Geometry
from mjnav.world.maze import Maze
from mjnav.world.render import AGENT_GROUP, HIDDEN_GROUP, SKY_GROUP

HIDDEN_Z = -5.0  # Height of sunk walls, goals and apples: far below the floor, out of every view.
GOAL_RADIUS_VISUAL = 0.22
APPLE_RADIUS_VISUAL = 0.1
NEAR_PLANE = 0.01  # Metres from a camera to its near clipping plane (the agent's eye to a wall: >= 0.16).
MAX_COMPILED_FOVY = 179  # The largest fovy MuJoCo's compiler accepts (it refuses fovy >= 180).
# The largest grid side compiled.  Cost grows fast with size: MuJoCo 3.17 parses a model in time
# quadratic in its geom count (one box per cell), and every raised wall is drawn in every frame.
# Measured on 2 shared cores with llvmpipe: 45x45 builds in 0.2 s and steps in 48 ms; 181x181
# builds in 19 s and steps in 0.9 s; 255x255 builds in 100 s and steps in 2 s, 0.6 GB.
MAX_MAZE_SIDE = 255


@dataclasses.dataclass(frozen=True)
class MazeModel:
    """A compiled model for mazes of one grid shape, with the ids the tasks need."""

    model: mujoco.MjModel
    shape: tuple[int, int]
    first_cell_geom: int  # Geom id of cell (0, 0); cell (r, c) is first_cell_geom + r * cols + c.
    first_wall_material: int  # Material id of texture 0 of the pool.
    goal_geom: int
    apple_geoms: tuple[int, ...]
    eye_camera: int
    top_camera: int

    def cell_geoms(self) -> np.ndarray:
        """Geom ids of the cell boxes as a (rows, cols) array."""
        rows, cols = self.shape
        return self.first_cell_geom + np.arange(rows * cols).reshape(rows, cols)


def maze_extent(shape: tuple[int, int], geometry: Geometry = GEOMETRY) -> float:
    """The model's ``stat.extent``: the diagonal of the maze's bounding box, in metres.

    Free cameras open on ``stat.center`` from ``1.5 * stat.extent`` away (MuJoCo's
    ``mjv_defaultFreeCamera``; dm_control.viewer's ``zoom_to_scene`` likewise), so with the
    diagonal as the extent a viewer's first view frames the whole maze.
    """
    rows, cols = shape
    s = geometry.cell_size
    return float(np.sqrt((cols * s) ** 2 + (rows * s) ** 2 + geometry.wall_height ** 2))


def check_shape(shape: tuple[int, int]) -> None:
    """Raises ValueError naming ``shape`` when a side exceeds :data:`MAX_MAZE_SIDE` cells."""
    rows, cols = shape
    if max(rows, cols) > MAX_MAZE_SIDE:
        raise ValueError(f"a {rows}x{cols} maze is too large: mjnav compiles mazes of at most "
                         f"{MAX_MAZE_SIDE} cells a side (MuJoCo's build time grows with the square "
                         "of the wall count; see mjnav.world.mjcf.MAX_MAZE_SIDE)")


def maze_xml(shape: tuple[int, int], max_apples: int, geometry: Geometry = GEOMETRY) -> str:
    """MJCF text of the model for mazes of ``shape`` (rows, cols); every cell starts as a wall.

    Raises ValueError for a shape past :data:`MAX_MAZE_SIDE` (see :func:`check_shape`).
    """
    check_shape(shape)
    rows, cols = shape
    g = geometry
    s = g.cell_size
    width, height = cols * s, rows * s
    cell_geoms = "\n".join(
        f'    <geom name="cell_{r}_{c}" type="box" size="{s / 2} {s / 2} {g.wall_height / 2}" '
        f'pos="{(c + 0.5) * s} {(rows - r - 0.5) * s} {g.wall_height / 2}" material="wall_00" '
        'contype="0" conaffinity="1"/>'
        for r in range(rows) for c in range(cols))
    apple_geoms = "\n".join(
        f'    <geom name="apple_{i}" type="sphere" size="{APPLE_RADIUS_VISUAL}" '
        f'pos="0 0 {HIDDEN_Z}" material="apple" group="{HIDDEN_GROUP}" contype="0" conaffinity="0"/>'
        for i in range(max_apples))
    texture_assets = "\n".join(
        f'    <texture name="wall_{i:02d}" type="2d" file="wall_{i:02d}.png"/>\n'
        f'    <material name="wall_{i:02d}" texture="wall_{i:02d}"/>'
        for i in range(textures.POOL_SIZE))
    top_z = g.wall_height + 10.0
    extent = maze_extent(shape, geometry)
    # MuJoCo's compiler refuses fovy >= 180 for every camera, though an orthographic camera's
    # fovy is a length (the view's height in metres); compile_model writes larger values.
    top_fovy = min(max(width, height), MAX_COMPILED_FOVY)
    return f"""<mujoco model="nav_maze_{rows}x{cols}">
  <compiler angle="radian"/>
  <option timestep="{g.physics_timestep}" integrator="implicitfast" gravity="0 0 0"/>
  <statistic extent="{extent!r}" center="{width / 2} {height / 2} {g.wall_height / 2}"/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <map znear="{NEAR_PLANE / extent!r}" zfar="{(2 * (width + height) + top_z) / extent!r}"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.55 0.55 0.55" specular="0 0 0"/>
  </visual>
  <asset>
{texture_assets}
    <material name="floor" rgba="0.42 0.40 0.37 1"/>
    <material name="sky" rgba="0.4 0.55 0.8 1" emission="0.5"/>
    <material name="goal" rgba="1 0.2 0.1 1" emission="0.6"/>
    <material name="apple" rgba="0.2 0.9 0.2 1" emission="0.4"/>
    <material name="agent" rgba="0.1 0.3 1 1"/>
  </asset>
  <worldbody>
    <geom name="sky" type="box" size="{width / 2 + 40} {height / 2 + 40} 0.01" material="sky"
          pos="{width / 2} {height / 2} {g.wall_height + 0.5}" group="{SKY_GROUP}" contype="0" conaffinity="0"/>
    <geom name="floor" type="plane" size="{width / 2} {height / 2} 1" pos="{width / 2} {height / 2} 0"
          material="floor" contype="0" conaffinity="0"/>
{cell_geoms}
    <geom name="goal" type="sphere" size="{GOAL_RADIUS_VISUAL}" pos="0 0 {HIDDEN_Z}" material="goal"
          contype="0" conaffinity="0"/>
{apple_geoms}
    <camera name="top" pos="{width / 2} {height / 2} {top_z}" xyaxes="1 0 0 0 1 0"
            projection="orthographic" fovy="{top_fovy}"/>
    <body name="agent" pos="0 0 {g.agent_radius}">
      <joint name="x" type="slide" axis="1 0 0"/>
      <joint name="y" type="slide" axis="0 1 0"/>
      <joint name="yaw" type="hinge" axis="0 0 1"/>
      <inertial pos="0 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
      <geom name="agent" type="sphere" size="{g.agent_radius}" material="agent" group="{AGENT_GROUP}"
            condim="1" contype="1" conaffinity="0" margin="{g.wall_touch_margin}"
            gap="{g.wall_touch_margin}"/>
      <site name="agent"/>
      <camera name="eye" pos="0 0 {g.eye_height - g.agent_radius}" xyaxes="0 -1 0 0 0 1"
              fovy="{g.camera_fovy}"/>
    </body>
  </worldbody>
  <actuator>
    <velocity name="forward" site="agent" gear="1 0 0 0 0 0" kv="40"/>
    <velocity name="strafe" site="agent" gear="0 1 0 0 0 0" kv="40"/>
    <velocity name="turn" joint="yaw" kv="0.4"/>
  </actuator>
</mujoco>
"""


def compile_model(shape: tuple[int, int], max_apples: int,
                  geometry: Geometry = GEOMETRY) -> MazeModel:
    """Compiles the model for mazes of ``shape`` and looks up the ids the tasks need."""
    assets = {f"wall_{i:02d}.png": png for i, png in enumerate(textures.pool_png_bytes())}
    model = mujoco.MjModel.from_xml_string(maze_xml(shape, max_apples, geometry), assets)

    def geom(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, name)

    def camera(name: str) -> int:
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)

    rows, cols = shape
    # The top view's true height in metres, past the compiler's check (see maze_xml).
    model.cam_fovy[camera("top")] = max(rows, cols) * geometry.cell_size
    return MazeModel(
        model=model,
        shape=tuple(shape),
        first_cell_geom=geom("cell_0_0"),
        first_wall_material=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, "wall_00"),
        goal_geom=geom("goal"),
        apple_geoms=tuple(geom(f"apple_{i}") for i in range(max_apples)),
        eye_camera=camera("eye"),
        top_camera=camera("top"),
    )


def place_maze(mm: MazeModel, maze: Maze, region_textures: dict[str, int],
               geometry: Geometry = GEOMETRY) -> None:
    """Raises the walls of ``maze`` and sinks its open cells; paints each wall by its region.

    ``region_textures`` maps each variation letter to an index into the texture pool.
    """
    if maze.shape != mm.shape:
        raise ValueError(f"maze shape {maze.shape} does not match the model's {mm.shape}")
    wall = maze.wall_mask
    ids = mm.cell_geoms()
    mm.model.geom_pos[ids, 2] = np.where(wall, geometry.wall_height / 2, HIDDEN_Z)
    mm.model.geom_group[ids] = np.where(wall, 0, HIDDEN_GROUP)  # Sunk boxes are not even drawn.
    texture = np.array([[region_textures[ch] for ch in row] for row in maze.variation_rows])
    mm.model.geom_matid[ids] = mm.first_wall_material + texture


def place_goal_and_apples(mm: MazeModel, goal_xy: tuple[float, float],
                          apple_xys: list[tuple[float, float]]) -> None:
    """Moves the goal and the first ``len(apple_xys)`` apples into place; sinks and hides the rest."""
    mm.model.geom_pos[mm.goal_geom] = (goal_xy[0], goal_xy[1], 0.35)
    for i, gid in enumerate(mm.apple_geoms):
        if i < len(apple_xys):
            mm.model.geom_pos[gid] = (apple_xys[i][0], apple_xys[i][1], 0.25)
            mm.model.geom_group[gid] = 0
        else:
            hide_apple(mm, i)


def hide_apple(mm: MazeModel, index: int) -> None:
    """Sinks apple ``index`` under the floor and out of the scene once it is collected."""
    gid = mm.apple_geoms[index]
    mm.model.geom_pos[gid, 2] = HIDDEN_Z
    mm.model.geom_group[gid] = HIDDEN_GROUP
