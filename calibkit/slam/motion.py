"""Robot motion models as pure jax functions (differentiable, vectorisable).

Frame: the robot's pose is (x_m, y_m, heading_rad) in the SLAM world frame (x, y on the
floor, heading counter-clockwise from world +x seen from above). Controls are what the
odometry reports for one step of duration ts_s.
"""

from .._jax import jnp


def wrap(a):
    """Angle(s) to [-pi, pi)."""
    return (a + jnp.pi) % (2 * jnp.pi) - jnp.pi


def tricycle(pose, u, ts_s, wheelbase_m):
    """One step of the 2017 thesis's tricycle: pose (3,), u = (v_mps, steer_rad) -> pose (3,).

    x' = x + Ts v cos h, y' = y + Ts v sin h, h' = h + Ts v tan(steer) / b (heading wrapped).
    """
    x, y, h = pose[0], pose[1], pose[2]
    v, a = u[0], u[1]
    return jnp.stack([x + ts_s * v * jnp.cos(h), y + ts_s * v * jnp.sin(h),
                      wrap(h + ts_s * v * jnp.tan(a) / wheelbase_m)])


def diff_drive(pose, u, ts_s, track_m=None):
    """One step of a differential drive: pose (3,), u = (v_mps, omega_radps) -> pose (3,),
    integrated along the arc's mid-heading (exact for constant v and omega to second order).
    track_m is unused (the controls are already body velocities); kept so both models
    take (pose, u, ts_s, geometry)."""
    x, y, h = pose[0], pose[1], pose[2]
    v, w = u[0], u[1]
    hm = h + 0.5 * ts_s * w
    return jnp.stack([x + ts_s * v * jnp.cos(hm), y + ts_s * v * jnp.sin(hm), wrap(h + ts_s * w)])


MODELS = {"tricycle": tricycle, "diff_drive": diff_drive}
