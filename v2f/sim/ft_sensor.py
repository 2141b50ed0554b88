"""The simulated wrist force/torque sensor: compensation, taring, noise, drift and delay.

MuJoCo's `force`/`torque` sensors report what link6 exerts on the sensor body and everything
below it, weight and inertia included, with no noise. This turns them into the wrench that
docs/robot.md defines (what the environment exerts on the tool, in the tcp frame, tared and
gravity-compensated) and then adds the imperfections of a real sensor.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import mujoco
import numpy as np

from v2f.errors import ConfigError


@dataclass(frozen=True)
class WrenchNoise:
    force_std_n: float = 0.0  # white noise per sample
    torque_std_nm: float = 0.0
    force_drift_n_per_sqrt_s: float = 0.0  # random-walk bias drift since the last tare
    torque_drift_nm_per_sqrt_s: float = 0.0
    delay_s: float = 0.0  # transport delay, rounded to whole control steps

    def __post_init__(self) -> None:
        for name, value in vars(self).items():
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"WrenchNoise.{name} must be a finite number >= 0, got {value}")


# An ATI Mini45-like sensor read over the arm's bus: ~0.06 N / 0.002 N m noise, slow drift.
WRENCH_NOISE_PRESETS = {
    "none": WrenchNoise(),
    "realistic": WrenchNoise(0.06, 0.002, 0.02, 0.001, 1 / 30),
}


class FTSensor:
    """Reads, compensates and degrades the MuJoCo F/T sensor at the control rate."""

    def __init__(
        self, model: mujoco.MjModel, sensor_body: str, site: str, tcp_site: str, noise: WrenchNoise, control_hz: float
    ) -> None:
        self.model, self.noise, self.control_dt = model, noise, 1.0 / control_hz
        self._body = model.body(sensor_body).id
        self._site = model.site(site).id
        self._tcp = model.site(tcp_site).id
        self._force_adr = model.sensor("ft_force").adr[0]
        self._torque_adr = model.sensor("ft_torque").adr[0]
        self._mass = float(model.body_subtreemass[self._body])
        self._delay_steps = int(round(noise.delay_s * control_hz))
        self.reset(np.random.default_rng(0))

    def reset(self, rng: np.random.Generator) -> None:
        self._rng = rng
        self._drift = np.zeros(6)
        self._bias = np.zeros(6)
        self._history: deque[np.ndarray] = deque(maxlen=self._delay_steps + 1)

    def compensated(self, data: mujoco.MjData) -> np.ndarray:
        """Environment wrench on the tool (6,), tcp frame, about the tcp: exact, untared, noiseless.

        Newton-Euler for the rigid subtree below the sensor: reading + external + m g = m a_com,
        with moments taken about the sensor site; rotational inertia terms are dropped (below
        1e-3 N m for these tools at the speeds used).
        """
        site_rot = data.site_xmat[self._site].reshape(3, 3)
        site_pos = data.site_xpos[self._site]
        force_read = site_rot @ data.sensordata[self._force_adr : self._force_adr + 3]
        torque_read = site_rot @ data.sensordata[self._torque_adr : self._torque_adr + 3]

        com = data.subtree_com[self._body]
        acc = np.empty(6)
        mujoco.mj_objectAcceleration(self.model, data, mujoco.mjtObj.mjOBJ_BODY, self._body, acc, 0)
        vel = np.empty(6)
        mujoco.mj_objectVelocity(self.model, data, mujoco.mjtObj.mjOBJ_BODY, self._body, vel, 0)
        lever = com - data.xipos[self._body]
        acc_com = acc[3:] + np.cross(acc[:3], lever) + np.cross(vel[:3], np.cross(vel[:3], lever))

        # MuJoCo's body accelerations already include -gravity (the world "accelerates" upwards).
        inertial = self._mass * acc_com
        force_env = inertial - force_read
        torque_env_site = np.cross(com - site_pos, inertial) - torque_read

        tcp_rot = data.site_xmat[self._tcp].reshape(3, 3)
        tcp_pos = data.site_xpos[self._tcp]
        torque_env_tcp = torque_env_site + np.cross(site_pos - tcp_pos, force_env)
        return np.concatenate([tcp_rot.T @ force_env, tcp_rot.T @ torque_env_tcp])

    def sample(self, data: mujoco.MjData) -> None:
        """Take this control step's reading into the delay line."""
        n = self.noise
        step = np.sqrt(self.control_dt)
        self._drift[:3] += self._rng.normal(0.0, n.force_drift_n_per_sqrt_s * step, 3)
        self._drift[3:] += self._rng.normal(0.0, n.torque_drift_nm_per_sqrt_s * step, 3)
        white = np.concatenate([self._rng.normal(0.0, n.force_std_n, 3), self._rng.normal(0.0, n.torque_std_nm, 3)])
        self._history.append(self.compensated(data) + self._drift - self._bias + white)

    def read(self) -> np.ndarray:
        """The delayed, tared, noisy wrench (6,), force then torque, tcp frame."""
        if not self._history:
            raise RuntimeError("FTSensor.read before any sample: call reset() and step() first")
        return self._history[0].copy()

    def tare(self, data: mujoco.MjData) -> None:
        """Zero at the present load, as averaging many samples on a real sensor would."""
        self._bias = self.compensated(data) + self._drift
        self._history.clear()
        self.sample(data)
