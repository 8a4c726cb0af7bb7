"""``irpo/Reach-v0``: panda-gym's Panda reach with the paper's precise goal (App. C.2).

It is panda-gym 3's ``PandaReach-v3`` (end-effector displacement control, sparse reward, gripper
blocked, robot base at (-0.6, 0, 0)) with ``distance_threshold = 0.01`` m and ``goal_range = 0.3``
m. (The paper's App. C.2.2 swaps the two parameters' names: panda-gym's default threshold is
0.05 and its default range 0.3, so a range of 0.01 would make nearly every goal start reached.)

- Goals are in panda-gym's frame (world coordinates): panda-gym samples them uniformly in
  ``[-r/2, r/2] × [-r/2, r/2] × [0, r]`` with r = ``goal_range``, which is exactly the box that the
  grid of ``datasets/reach.toml`` covers (x, y on odd hundredths in ±0.15, z in 0..0.30), so a grid
  centre *is* the goal position. ``reset(options={"goal": (x, y, z)})`` sets that episode's goal;
  without it the goal is panda-gym's uniform draw from the seeded generator.
- Observation: a dict of float32 arrays, ``observation`` = end-effector position and velocity
  (6), ``achieved_goal`` = end-effector position, ``desired_goal`` = the goal.
- Action: end-effector displacement in [-1, 1]^3, times 0.05 m per step (panda-gym).
- Each step: ``reward = -(d > 0.01)``, ``terminated = d < 0.01``, ``info["is_success"] = d < 0.01``
  with d the end-effector-to-goal distance after the step (panda-gym's own check); the
  registered env truncates at 50 steps. An episode's length is the number of actions up to and
  including the one that reached the goal.

The step is panda-gym's (``Panda.set_action``, ``PyBullet.step``, ``RobotTaskEnv._get_obs``), its
PyBullet calls made straight through ``pybullet`` with this env's client, body and link: the same
calls with the same arguments, without ``BulletClient``'s partial built on every attribute read
and with one ``getLinkState`` for the end effector's position and velocity where panda-gym makes
three. The numbers are panda-gym's, bit for bit (a test replays recorded episodes).

:class:`ReachP` is the paper's demonstrator, Eq. 9 with η = 1.5.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np

from irpo_data.base.errors import InvalidData
from irpo_train.tasks.quiet import native_output_silenced

with native_output_silenced():  # PyBullet prints its build time on import
    import pybullet
    from panda_gym.envs.core import RobotTaskEnv
    from panda_gym.envs.robots.panda import Panda
    from panda_gym.envs.tasks.reach import Reach
    from panda_gym.pybullet import PyBullet
    from panda_gym.utils import distance

DISTANCE_THRESHOLD = 0.01
GOAL_RANGE = 0.3
ROBOT_BASE = np.array([-0.6, 0.0, 0.0])
EE_DOWN = (1.0, 0.0, 0.0, 0.0)
"""The end-effector orientation that panda-gym's ee control asks its IK for."""
EE_MOVE = 0.05
"""Metres of end-effector displacement per unit of action (panda-gym's)."""


class ReachEnv(RobotTaskEnv):
    """Panda reach with ``distance_threshold`` 0.01 m and goals settable on reset.

    ``render_mode`` and ``renderer`` are panda-gym's ("rgb_array"/"human", "Tiny"/"OpenGL").
    """

    def __init__(
        self,
        render_mode: str = "rgb_array",
        reward_type: str = "sparse",
        distance_threshold: float = DISTANCE_THRESHOLD,
        goal_range: float = GOAL_RANGE,
        renderer: str = "Tiny",
    ) -> None:
        with native_output_silenced():  # and its connection options on connect
            sim = PyBullet(render_mode=render_mode, renderer=renderer)
        robot = Panda(sim, block_gripper=True, base_position=ROBOT_BASE, control_type="ee")
        task = Reach(sim, get_ee_position=robot.get_ee_position, reward_type=reward_type,
                     distance_threshold=distance_threshold, goal_range=goal_range)
        self._start_state: int | None = None  # before super().__init__, which resets
        self._bind_pybullet(sim, robot)  # before super().__init__, whose reset reads the obs
        super().__init__(robot, task)
        # RobotTaskEnv mutates its class-level metadata; give this env its own copy.
        self.metadata = {**RobotTaskEnv.metadata, "render_fps": 1 / self.sim.dt}

    def _bind_pybullet(self, sim: PyBullet, robot: Panda) -> None:
        """The PyBullet functions the step calls, bound to this env's client, and their fixed
        arguments: the robot's body, end-effector link, joints and forces."""
        client = sim.physics_client._client
        self._link_state = functools.partial(pybullet.getLinkState, physicsClientId=client)
        self._ik = functools.partial(pybullet.calculateInverseKinematics, physicsClientId=client)
        self._motors = functools.partial(pybullet.setJointMotorControlArray,
                                         physicsClientId=client)
        self._substep = functools.partial(pybullet.stepSimulation, physicsClientId=client)
        self._body, self._ee = sim._bodies_idx[robot.body_name], robot.ee_link
        self._joints, self._forces = robot.joint_indices.tolist(), robot.joint_forces.tolist()
        self._substeps = range(sim.n_substeps)
        self._action_low, self._action_high = robot.action_space.low, robot.action_space.high

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """panda-gym's reset (arm to its neutral pose, goal drawn from the env's generator), then
        ``options["goal"]``, if given, replaces the goal.

        Unlike panda-gym 3.0.7, whose reset re-seeds the task's generator from the OS when no seed
        is given, the task draws from the env's ``np_random``: a seeded env gives the same goals
        as panda-gym with that seed on its first reset, and then stays deterministic."""
        gym.Env.reset(self, seed=seed)
        self.task.np_random = self.np_random
        with self.sim.no_rendering():
            self._restore_start()
            self.robot.reset()
            self.task.reset()
        observation = self._get_obs()
        if options is not None and options.get("goal") is not None:
            goal = np.asarray(options["goal"], np.float64).reshape(-1)
            if goal.shape != (3,) or not np.isfinite(goal).all():
                raise InvalidData(f"a reach goal is a finite (x, y, z) in metres, got {goal}")
            self.task.goal = goal.copy()
            self.sim.set_base_pose("target", goal, np.array([0.0, 0.0, 0.0, 1.0]))
            observation = self._get_obs()
        success = self.task.is_success(observation["achieved_goal"], self.task.get_goal())
        return observation, {"is_success": bool(success)}

    def _restore_start(self) -> None:
        """Every episode starts from the same simulator state, contact points included.

        PyBullet warm-starts its contact solver from the previous step's contacts, and resetting
        joint angles does not clear them: without this, an episode that touches the table could
        differ (by 3e-4 m in one step, measured) depending on which episodes this process ran
        before, so the same goals gave different data with 1 or 2 workers."""
        client = self.sim.physics_client
        if self._start_state is None:
            client.setPhysicsEngineParameter(deterministicOverlappingPairs=1)
            self.robot.reset()
            self._start_state = client.saveState()
        else:
            client.restoreState(stateId=self._start_state)

    def step(self, action: np.ndarray
             ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """panda-gym's ``RobotTaskEnv.step`` (see the module docstring)."""
        self._set_action(np.asarray(action, dtype=np.float32))
        for _ in self._substeps:
            self._substep()
        goal = self.task.get_goal()
        observation = self._observation(goal)
        # panda-gym's Reach.is_success and Reach.compute_reward, from one distance
        d = distance(observation["achieved_goal"], goal)
        threshold = self.task.distance_threshold
        terminated = bool(d < threshold)
        if self.task.reward_type == "sparse":
            reward = -1.0 if d > threshold else -0.0  # float(-np.array(d > threshold, float32))
        else:
            reward = float(-d.astype(np.float32))
        return observation, reward, terminated, False, {"is_success": terminated}

    def _set_action(self, action: np.ndarray) -> None:
        """panda-gym's ``Panda.set_action`` for end-effector control with the gripper blocked:
        the IK toward the end effector moved by the clipped action, fingers closed."""
        dx, dy, dz = (action.clip(self._action_low, self._action_high)[:3] * EE_MOVE).tolist()
        x, y, z = self._link_state(self._body, self._ee)[0]
        z += dz
        target = (x + dx, y + dy, 0.0 if z < 0.0 else z)  # np.max((0, z)): -0.0 and NaN stay
        arm = self._ik(self._body, self._ee, target, EE_DOWN)
        self._motors(self._body, self._joints, pybullet.POSITION_CONTROL,
                     targetPositions=[*arm[:7], 0.0, 0.0], forces=self._forces)

    def _get_obs(self) -> dict[str, np.ndarray]:
        """panda-gym's observation: end-effector position and velocity, the position, the goal."""
        return self._observation(self.task.get_goal())

    def _observation(self, goal: np.ndarray) -> dict[str, np.ndarray]:
        """:meth:`_get_obs` with the goal given, from one ``getLinkState``."""
        state = self._link_state(self._body, self._ee, computeLinkVelocity=1)
        position, velocity = state[0], state[6]
        return {"observation": np.array(position + velocity, np.float32),
                "achieved_goal": np.array(position, np.float32),
                "desired_goal": goal.astype(np.float32)}


class ReachP:
    """The reach demonstrator (paper Eq. 9): ``a = clip(η · (g − x_ee), −1, 1)``, η = 1.5, from
    the observation's ``desired_goal`` and ``achieved_goal``. It has no state."""

    def __init__(self, gain: float = 1.5) -> None:
        self.gain = gain

    def reset(self) -> None:
        """Nothing to clear (a P controller)."""

    def __call__(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        error = np.asarray(obs["desired_goal"]) - np.asarray(obs["achieved_goal"])
        return np.clip(self.gain * error, -1.0, 1.0).astype(np.float32)
