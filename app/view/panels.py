"""Live uPlot panels of the view: the last seconds of the run, seconds since its start on the x axis.

Each time panel plots the min/max envelope of its signals (LiveWindow) in clinical units (app/units), each
labelled in words with its thesis symbol: LV and AO pressure (the patient's w, the reference behaviour
y_ref and the rig's measured y, mmHg gauge),
levels (mm), pump flow Q_p and backflow (L/min), the pneumatic valve slides (−1 .. 1) with the
pinch-valve slide x_hv (steps, right axis). The pressure-volume panel plots the patient's LV pressure w_lv
against its volume V_LV (mL) over the last PV_BEATS beats at the window's sample rate; it stays
hidden while the telemetry has no finite `v_lv_m3`.

The x scales are not time scales (uPlot's default would print epoch dates). The PV panel's x axis is
volume, not sorted, so its range is fixed and moved in steps of PV_RANGE_STEP_ML as the loop moves
(uPlot windows a moving x range by binary search, which needs sorted x).
"""

import math
from typing import Callable, NamedTuple

import numpy as np
import viser.uplot as up

from app.units import abs_pa_to_gauge_mmhg, bpm_to_cycle_s, m3_to_ml, m3s_to_lmin, m_to_mm

PV_BEATS = 3
"""Beats the pressure-volume loop shows."""
PV_RANGE_STEP_ML = 20.0
"""The PV panel's volume axis snaps to multiples of this, mL."""


class Trace(NamedTuple):
    """One plotted signal."""

    label: str
    column: str
    convert: Callable
    stroke: str
    dash: tuple = ()
    scale: str = "y"


class TimePanel(NamedTuple):
    """One time plot."""

    title: str
    traces: tuple
    right_axis: str | None = None
    """Label of a second y axis (scale "right") on the right, if any trace uses it."""


def _identity(x):
    return x


_LV, _AO, _REF = "#c62828", "#1565c0", "#555555"
TIME_PANELS = (
    TimePanel("LV pressure [mmHg]", (
        Trace("patient w_LV", "w_lv_Pa", abs_pa_to_gauge_mmhg, _REF, (4, 3)),
        Trace("reference y_ref,LV", "y_ref_lv_Pa", abs_pa_to_gauge_mmhg, "#ef9a9a"),
        Trace("rig y_LV", "sensor_p_lv_Pa", abs_pa_to_gauge_mmhg, _LV))),
    TimePanel("AO pressure [mmHg]", (
        Trace("patient w_AO", "w_ao_Pa", abs_pa_to_gauge_mmhg, _REF, (4, 3)),
        Trace("reference y_ref,AO", "y_ref_ao_Pa", abs_pa_to_gauge_mmhg, "#90caf9"),
        Trace("rig y_AO", "sensor_p_ao_Pa", abs_pa_to_gauge_mmhg, _AO))),
    TimePanel("Levels [mm]", (
        Trace("LV h_LV", "sensor_h_lv_m", m_to_mm, _LV),
        Trace("AO h_AO", "sensor_h_ao_m", m_to_mm, _AO),
        Trace("target w_h,AO", "w_h_ao_m", m_to_mm, _REF, (4, 3)))),
    TimePanel("Flows [L/min]", (
        Trace("pump Q_p", "sensor_q_pump_m3_s", m3s_to_lmin, "#2e7d32"),
        Trace("backflow Q_back", "sensor_q_back_m3_s", m3s_to_lmin, "#ef6c00"))),
    TimePanel("Valve slides [−1..1] · x_hv [steps]", (
        Trace("x_pv,LV", "command_x_pv_lv", _identity, _LV),
        Trace("x_pv,AO", "command_x_pv_ao", _identity, _AO),
        Trace("x_hv", "sensor_x_hv_steps", _identity, "#6a1b9a", scale="right")), right_axis="x_hv [steps]"),
)
PV_TITLE = f"LV pressure–volume, last {PV_BEATS} beats"
PV_COLUMNS = ("w_lv_Pa", "v_lv_m3", "hr_bpm")
PANEL_COLUMNS = tuple(dict.fromkeys([t.column for p in TIME_PANELS for t in p.traces] + list(PV_COLUMNS)))
"""Telemetry columns the panels read."""

_X_SCALE = {"x": up.Scale(time=False)}
_X_AXIS = up.Axis(label="t [s] since start", size=40)


def _series(trace: Trace) -> up.Series:
    series = up.Series(label=trace.label, stroke=trace.stroke, width=1.5, scale=trace.scale)
    if trace.dash:
        series["dash"] = trace.dash
    return series


def pv_range_ml(v_ml: np.ndarray) -> tuple[float, float]:
    """Volume axis range: the loop's extent widened to multiples of PV_RANGE_STEP_ML."""
    finite = v_ml[np.isfinite(v_ml)]
    if len(finite) == 0:
        return (0.0, PV_RANGE_STEP_ML)
    low = math.floor(finite.min() / PV_RANGE_STEP_ML) * PV_RANGE_STEP_ML
    high = math.ceil(finite.max() / PV_RANGE_STEP_ML) * PV_RANGE_STEP_ML
    return (low, max(high, low + PV_RANGE_STEP_ML))


class Panels:
    """The uPlot handles in a viser GUI; `update(window)` pushes the window (inside server.atomic())."""

    def __init__(self, gui) -> None:
        empty = np.zeros(2)
        self.time_plots = []
        for panel in TIME_PANELS:
            scales, axes = dict(_X_SCALE), [_X_AXIS, up.Axis(size=50)]
            if panel.right_axis is not None:
                scales["right"] = up.Scale(auto=True)
                axes.append(up.Axis(scale="right", side=1, label=panel.right_axis, size=60,
                                    grid=up.Axis_Grid(show=False)))
            handle = gui.add_uplot(
                (empty,) * (1 + len(panel.traces)), (up.Series(label="t [s]"),) + tuple(map(_series, panel.traces)),
                title=panel.title, scales=scales, axes=tuple(axes), legend=up.Legend(show=True, live=False),
                cursor=up.Cursor(show=False), aspect=2.2)
            self.time_plots.append((panel, handle))
        self._pv_range = (0.0, PV_RANGE_STEP_ML)
        self.pv = gui.add_uplot(
            (empty, empty), (up.Series(label="V_LV [mL]"), up.Series(label="p_LV [mmHg]", stroke=_LV, width=1.5)),
            title=PV_TITLE, scales=self._pv_scales(),
            axes=(up.Axis(label="V_LV [mL]", size=40), up.Axis(label="p_LV [mmHg]", size=60)),
            legend=up.Legend(show=False),
            cursor=up.Cursor(show=False), aspect=1.4, visible=False)

    def _pv_scales(self) -> dict:
        return {"x": up.Scale(time=False, auto=False, range=self._pv_range)}

    def update(self, window) -> None:
        """Show the window's envelope in the time panels and its samples in the PV panel."""
        env = window.envelope
        if len(env) < 2:
            return
        t = env[:, 0]
        for panel, handle in self.time_plots:
            handle.data = (t,) + tuple(trace.convert(env[:, window.col(trace.column)]) for trace in panel.traces)
        self._update_pv(window)

    def _update_pv(self, window) -> None:
        samples = window.samples
        v = samples[:, window.col("v_lv_m3")]
        hr = float(window.latest[window.col("hr_bpm")])
        shown = "v_lv_m3" in window.present and bool(np.isfinite(v).any()) and hr > 0.0
        if shown:
            recent = samples[:, 0] >= samples[-1, 0] - PV_BEATS * bpm_to_cycle_s(hr)
            v_ml = m3_to_ml(v[recent])
            p_mmHg = abs_pa_to_gauge_mmhg(samples[recent, window.col("w_lv_Pa")])
            pv_range = pv_range_ml(v_ml)
            if pv_range != self._pv_range:
                self._pv_range = pv_range
                self.pv.scales = self._pv_scales()
            self.pv.data = (v_ml, p_mmHg)
        self.pv.visible = shown

