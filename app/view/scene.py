"""3D twin of the rig in a viser scene: built once, then animated from the newest telemetry row.

Geometry in metres from the rig's constants (reservoir cross-section A and height V0/A = 130 mm,
thesis Table 2.4); the piping is schematic. Left the LV reservoir, right the AO reservoir, each a
transparent tank with its fluid column at the measured level and the air above it coloured by its
gauge pressure (blue 0 mmHg .. red 150 mmHg). Below them the pump line LV -> HeartMate 3 -> AO, with
an arrow whose length and direction follow Q_p; under it the backflow line AO -> LV through the pinch
valve (atraumatic design; its slide closes the tube as x_hv goes from the open to the closed slide)
or the gear pump (state-of-the-art design; blue at 0 V .. red at U_gp's 3.3 V limit, Table 3.1), with an arrow following the backflow.

Which backflow actuator is shown is the run's design, from its start document (in the telemetry ring's
header, app/engine/execution/documents.py): the gear pump for sota, the pinch valve for atraumatic.
"""

import math

import numpy as np
import viser

from app.engine.limits import GEAR_PUMP_VOLTAGE_V
from app.engine.plant.rig_params import NOMINAL_RIG, PINCH_CLOSED_STEPS, PINCH_OPEN_STEPS
from app.units import abs_pa_to_gauge_mmhg, hz_to_rpm, m3s_to_lmin, m_to_mm

SCENE_COLUMNS = ("sensor_p_lv_Pa", "sensor_p_ao_Pa", "sensor_h_lv_m", "sensor_h_ao_m", "sensor_q_pump_m3_s",
                 "sensor_q_back_m3_s", "sensor_x_hv_steps", "sensor_pump_speed_Hz", "command_u_gp_V")
"""Telemetry columns the twin reads."""

PRESSURE_COLOUR_MMHG = (0.0, 150.0)
"""Gauge pressures drawn fully blue and fully red, mmHg (display scale only)."""
FLOW_FULL_SCALE_L_MIN = 8.0
"""Flow drawn as a full-length arrow, L/min (display scale only)."""
ROTOR_DISPLAY_FRACTION = 0.02
"""The drawn rotor turns at this fraction of the real speed (4450 rpm would alias at 30 frames/s)."""

_RADIUS_M = math.sqrt(NOMINAL_RIG.area_m2 / math.pi)
_HEIGHT_M = NOMINAL_RIG.v0_m3 / NOMINAL_RIG.area_m2
_X_M = {"lv": -0.12, "ao": 0.12}
_Z_PUMP_M, _Z_BACK_M = -0.05, -0.11
_ARROW_MAX_M = 0.09
_PUMP_ARROW_M = (_X_M["lv"] + 0.03, -0.03, _Z_PUMP_M + 0.012)
_BACK_ARROW_M = (_X_M["ao"] - 0.03, -0.03, _Z_BACK_M + 0.012)
_TUBE_M = NOMINAL_RIG.tube_diameter_m
_GLASS, _PIPE, _FLUID = (190, 200, 215), (120, 120, 130), (190, 40, 40)


def blue_red(fraction: float) -> tuple[int, int, int]:
    """RGB from blue (0) to red (1), clipped; grey for NaN."""
    if not math.isfinite(fraction):
        return (128, 128, 128)
    f = min(max(fraction, 0.0), 1.0)
    return (int(40 + 200 * f), 60, int(240 - 200 * f))


def pressure_colour(p_mmHg: float) -> tuple[int, int, int]:
    """RGB of a gauge pressure on the blue-red scale PRESSURE_COLOUR_MMHG."""
    low, high = PRESSURE_COLOUR_MMHG
    return blue_red((p_mmHg - low) / (high - low))


def arrow_points(start: tuple, direction: tuple, q_m3_s: float) -> np.ndarray:
    """One arrow [1, 2, 3] from start along the unit direction, its length ∝ the flow (reversed if negative)."""
    q = m3s_to_lmin(q_m3_s) if math.isfinite(q_m3_s) else 0.0
    length = _ARROW_MAX_M * min(max(q / FLOW_FULL_SCALE_L_MIN, -1.0), 1.0)
    begin = np.array(start, float)
    return np.array([[begin, begin + length * np.array(direction, float)]])


def _finite(value: float, fallback: float) -> float:
    return value if math.isfinite(value) else fallback


class _Props:
    """Assigns a node's prop only when its value changed since the last assignment here (viser's own
    check comes after a type cast that costs some 30 µs a prop, most of a frame's CPU)."""

    def __init__(self) -> None:
        self._last: dict = {}

    def set(self, handle, prop: str, value) -> None:
        key = (id(handle), prop)
        if self._last.get(key) != value:
            setattr(handle, prop, np.array(value) if prop == "points" else value)
            self._last[key] = value


class _Reservoir:
    """One tank: glass, fluid column, coloured air, label."""

    def __init__(self, scene, key: str, title: str) -> None:
        root = f"/rig/{key}"
        scene.add_frame(root, show_axes=False, position=(_X_M[key], 0.0, 0.0))
        scene.add_cylinder(f"{root}/tank", radius=_RADIUS_M, height=_HEIGHT_M, color=_GLASS, opacity=0.3, side="back",
                           position=(0.0, 0.0, _HEIGHT_M / 2))
        self.fluid = scene.add_cylinder(f"{root}/fluid", radius=0.96 * _RADIUS_M, height=_HEIGHT_M, color=_FLUID,
                                        position=(0.0, 0.0, _HEIGHT_M / 4), scale=(1.0, 1.0, 0.5))
        self.air = scene.add_cylinder(f"{root}/air", radius=0.96 * _RADIUS_M, height=_HEIGHT_M,
                                      color=pressure_colour(0.0), opacity=0.6,
                                      position=(0.0, 0.0, 3 * _HEIGHT_M / 4), scale=(1.0, 1.0, 0.5))
        self.label = scene.add_label(f"{root}/label", title, position=(0.0, 0.0, _HEIGHT_M + 0.01),
                                     anchor="bottom-center", font_screen_scale=1.2)
        self.title = title

    def update(self, props: _Props, p_abs_Pa: float, h_m: float) -> None:
        p_mmHg = abs_pa_to_gauge_mmhg(p_abs_Pa)
        fill = round(min(max(_finite(h_m, 0.0) / _HEIGHT_M, 1e-3), 1.0), 3)
        props.set(self.fluid, "scale", (1.0, 1.0, fill))
        props.set(self.fluid, "position", (0.0, 0.0, fill * _HEIGHT_M / 2))
        props.set(self.air, "scale", (1.0, 1.0, max(1.0 - fill, 1e-3)))
        props.set(self.air, "position", (0.0, 0.0, (1.0 + fill) * _HEIGHT_M / 2))
        props.set(self.air, "color", pressure_colour(p_mmHg))
        props.set(self.label, "text", f"{self.title}  {p_mmHg:.0f} mmHg · {m_to_mm(h_m):.1f} mm")


class RigTwin:
    """The twin's scene nodes (module docstring); `update(window)` animates them, inside server.atomic()."""

    def __init__(self, scene) -> None:
        self.reservoirs = {"lv": _Reservoir(scene, "lv", "LV"), "ao": _Reservoir(scene, "ao", "AO")}
        lv, ao = _X_M["lv"], _X_M["ao"]
        pipes = np.array([
            [[lv + 0.01, 0, 0], [lv + 0.01, 0, _Z_PUMP_M]], [[lv + 0.01, 0, _Z_PUMP_M], [ao - 0.01, 0, _Z_PUMP_M]],
            [[ao - 0.01, 0, _Z_PUMP_M], [ao - 0.01, 0, 0]],
            [[ao + 0.02, 0, 0], [ao + 0.02, 0, _Z_BACK_M]], [[ao + 0.02, 0, _Z_BACK_M], [lv - 0.02, 0, _Z_BACK_M]],
            [[lv - 0.02, 0, _Z_BACK_M], [lv - 0.02, 0, 0]],
        ])
        scene.add_line_segments("/rig/pipes", pipes, _PIPE, thickness=_TUBE_M)
        scene.add_cylinder("/rig/hm3/body", radius=0.028, height=0.022, color=(70, 90, 110),
                           position=(0.0, -0.012, _Z_PUMP_M), wxyz=_about_x(math.pi / 2))
        self.rotor = scene.add_box("/rig/hm3/rotor", color=(240, 200, 60), dimensions=(0.05, 0.006, 0.006),
                                   position=(0.0, -0.025, _Z_PUMP_M))
        self.pump_label = scene.add_label("/rig/hm3/label", "HeartMate 3", position=(0.0, -0.03, _Z_PUMP_M + 0.03),
                                          anchor="bottom-center")
        self.pump_arrow = scene.add_arrows("/rig/flow/pump", arrow_points(_PUMP_ARROW_M, (1, 0, 0), 0.0),
                                           (30, 150, 60), shaft_radius=0.003, head_radius=0.008, head_length=0.015)
        self.back_arrow = scene.add_arrows("/rig/flow/back", arrow_points(_BACK_ARROW_M, (-1, 0, 0), 0.0),
                                           (30, 150, 60), shaft_radius=0.003, head_radius=0.008, head_length=0.015)
        self.pinch = scene.add_frame("/rig/pinch", show_axes=False, position=(0.0, 0.0, _Z_BACK_M))
        scene.add_box("/rig/pinch/anvil", color=(90, 90, 90), dimensions=(0.03, 0.03, 0.008),
                      position=(0.0, 0.0, -_TUBE_M / 2 - 0.004))
        self.slide = scene.add_box("/rig/pinch/slide", color=(90, 90, 200), dimensions=(0.03, 0.03, 0.008),
                                   position=(0.0, 0.0, _TUBE_M / 2 + 0.004))
        self.gear = scene.add_cylinder("/rig/gear_pump", radius=0.018, height=0.03, color=(90, 90, 90),
                                       position=(0.0, 0.0, _Z_BACK_M), wxyz=_about_x(math.pi / 2), visible=False)
        self.back_label = scene.add_label("/rig/back_label", "backflow", position=(0.0, 0.0, _Z_BACK_M - 0.02),
                                          anchor="top-center")
        self._rotor_angle = 0.0
        self._props = _Props()

    def update(self, window, dt_s: float, design: str) -> None:
        """Show the window's newest row on the rig of `design` (sota | atraumatic); dt_s is the time since the
        previous frame (turns the rotor)."""
        props, row = self._props, window.latest
        v = {name: float(row[window.col(name)]) for name in SCENE_COLUMNS}
        self.reservoirs["lv"].update(props, v["sensor_p_lv_Pa"], v["sensor_h_lv_m"])
        self.reservoirs["ao"].update(props, v["sensor_p_ao_Pa"], v["sensor_h_ao_m"])
        speed_Hz = _finite(v["sensor_pump_speed_Hz"], 0.0)
        turn = 2 * math.pi * speed_Hz * ROTOR_DISPLAY_FRACTION * dt_s
        self._rotor_angle = (self._rotor_angle + turn) % (2 * math.pi)
        props.set(self.rotor, "wxyz", _about_y(round(self._rotor_angle, 2)))
        q_p, q_back = v["sensor_q_pump_m3_s"], v["sensor_q_back_m3_s"]
        props.set(self.pump_label, "text",
                  f"HeartMate 3  {hz_to_rpm(speed_Hz):.0f} rpm · Q_p {m3s_to_lmin(q_p):.2f} L/min")
        props.set(self.pump_arrow, "points", _rounded(arrow_points(_PUMP_ARROW_M, (1, 0, 0), q_p)))
        props.set(self.back_arrow, "points", _rounded(arrow_points(_BACK_ARROW_M, (-1, 0, 0), q_back)))
        gear_pump = design == "sota"
        props.set(self.gear, "visible", gear_pump)
        props.set(self.pinch, "visible", not gear_pump)
        if gear_pump:
            u = _finite(v["command_u_gp_V"], 0.0)
            props.set(self.gear, "color", blue_red(u / GEAR_PUMP_VOLTAGE_V.high))
            actuator = f"gear pump {u:.2f} V"
        else:
            x_hv = v["sensor_x_hv_steps"]
            closed = min(max((_finite(x_hv, PINCH_OPEN_STEPS) - PINCH_OPEN_STEPS)
                             / (PINCH_CLOSED_STEPS - PINCH_OPEN_STEPS), 0.0), 1.0)
            props.set(self.slide, "position", (0.0, 0.0, round(_TUBE_M / 2 + 0.004 - closed * _TUBE_M, 4)))
            actuator = f"pinch valve {x_hv:.0f} steps"
        props.set(self.back_label, "text", f"{actuator} · backflow {m3s_to_lmin(q_back):.2f} L/min")


def _rounded(points: np.ndarray) -> tuple:
    """Arrow points to 0.5 mm, as a hashable tuple."""
    return (tuple(tuple(round(float(c) * 2000) / 2000 for c in p) for p in points[0]),)


def _about_x(angle: float) -> tuple:
    return tuple(viser.transforms.SO3.from_x_radians(angle).wxyz)


def _about_y(angle: float) -> tuple:
    return tuple(viser.transforms.SO3.from_y_radians(angle).wxyz)
