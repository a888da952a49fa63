"""Monitoring without a token: /healthz, /metrics (Prometheus text), and the live page."""

from __future__ import annotations

import math
from importlib import resources

from fastapi import APIRouter, Response, status
from fastapi.responses import HTMLResponse, PlainTextResponse

from fieldrig.live.acquisition import CameraState
from fieldrig.service.deps import RigViewDep
from fieldrig.service.models import Health
from fieldrig.service.routers.live import drops_by_cause
from fieldrig.service.view import RigView

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, responses={503: {"model": Health}})
def healthz(rig: RigViewDep, response: Response) -> Health:
    """200 when the rig can record a shot; 503 naming every standing fault (LiveRig.faults:
    cameras, controller, recorder, disk, the last shot's recording fault)."""
    faults = rig.faults()
    if faults:
        response.status_code = status.HTTP_503_SERVICE_UNAVAILABLE
    return Health(ok=not faults, state=rig.machine.state.value, detail="; ".join(faults),
                  faults=faults)


def _label(value: str) -> str:
    return value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")


def _number(value: float) -> str:
    """A sample value as the exposition format spells it (NaN, +Inf, -Inf)."""
    if isinstance(value, int):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return "NaN"
    if math.isinf(value):
        return "+Inf" if value > 0 else "-Inf"
    return repr(value)


def prometheus_text(rig: RigView) -> str:
    """The rig's counters in the Prometheus text exposition format (written by hand)."""
    lines: list[str] = []

    def metric(name: str, kind: str, help_text: str,
               samples: list[tuple[dict[str, str], float | None]]) -> None:
        """Samples without a value yet (None: no shot measured) are left out."""
        lines.append(f"# HELP {name} {help_text.replace(chr(92), chr(92) * 2)}")
        lines.append(f"# TYPE {name} {kind}")
        for labels, value in samples:
            if value is None:
                continue
            text = ",".join(f'{k}="{_label(v)}"' for k, v in labels.items())
            lines.append(f"{name}{{{text}}} {_number(value)}" if text else f"{name} {_number(value)}")

    workers = rig.workers.items()
    metric("fieldrig_camera_events_total", "counter", "Events received from the camera.",
           [({"camera": n}, w.stats.events) for n, w in workers])
    metric("fieldrig_camera_trigger_edges_total", "counter", "Trigger edges received.",
           [({"camera": n}, w.stats.triggers) for n, w in workers])
    metric("fieldrig_camera_rate_events_per_second", "gauge", "Event rate over the last second.",
           [({"camera": n}, w.stats.rate_ev_s) for n, w in workers])
    metric("fieldrig_camera_source_dropped_events_total", "counter",
           "Events the camera or its driver reported lost.",
           [({"camera": n}, w.stats.source_dropped) for n, w in workers])
    metric("fieldrig_camera_streaming", "gauge", "1 while the camera streams.",
           [({"camera": n}, int(w.stats.state == CameraState.STREAMING)) for n, w in workers])
    metric("fieldrig_camera_temperature_celsius", "gauge", "Sensor temperature where reported.",
           [({"camera": n}, w.stats.temperature_c) for n, w in workers if w.stats.temperature_c is not None])
    bus = rig.bus.stats()
    # The live extractor's bus drops include what it did not need (outside every shot
    # window): its losses are in fieldrig_dropped_events_total below, by cause.
    metric("fieldrig_bus_dropped_events_total", "counter", "Events a bus consumer lost (full queue).",
           [({"consumer": s.name}, s.dropped_events) for s in bus if s.name != "live"])
    metric("fieldrig_dropped_events_total", "counter",
           "Events lost or not read within shot windows, per camera and cause: camera (the "
           "camera or its driver), bus (the queue to the recorder), extractor_skipped and "
           "extractor_thinned (the live extractor; the recording has them).",
           [({"camera": camera, "cause": cause}, n)
            for camera, causes in drops_by_cause(rig).items()
            for cause, n in causes.model_dump().items()])
    metric("fieldrig_bus_queued_events", "gauge", "Events waiting in a consumer's queue.",
           [({"consumer": s.name}, s.queued_events) for s in bus])
    metric("fieldrig_bus_delivered_events_total", "counter", "Events delivered to a consumer.",
           [({"consumer": s.name}, s.delivered_events) for s in bus])
    state = rig.machine.state.value
    metric("fieldrig_shot_state", "gauge", "1 for the current shot state.",
           [({"state": s}, int(s == state)) for s in ("idle", "armed", "triggered", "recording", "finalizing")])
    metric("fieldrig_shots_finalized_total", "counter", "Shots closed since start.",
           [({}, rig.shots_finalized)])
    metric("fieldrig_controller_connected", "gauge", "1 while the pulse controller answers.",
           [({}, int(rig.controller.status().connected))])
    metric("fieldrig_recorder_flushes_total", "counter", "Timed flushes of the open shot file.",
           [({}, rig.recorder.flushes)])
    metric("fieldrig_faults", "gauge", "Standing faults: the reasons /healthz answers 503 with.",
           [({}, len(rig.faults()))])
    if rig.extractor is not None:
        live = rig.extractor.stats()
        metric("fieldrig_live_skipped_events_total", "counter",
               "Events the live extractor skipped to keep up.", [({}, live.get("skipped_events", 0))])
        metric("fieldrig_live_thinned_events_total", "counter",
               "Events the live extractor passed over while it read a sample of each packet.",
               [({}, live.get("thinned_events", 0))])
        metric("fieldrig_live_not_needed_events_total", "counter",
               "Events outside every shot window the live extractor passed by (not drops).",
               [({}, live.get("not_needed_events", 0))])
        metric("fieldrig_live_keep_every", "gauge",
               "The live extractor reads one run of events in this many (1: all of them).",
               [({}, live.get("keep_every", 1))])
        metric("fieldrig_live_latency_p99_seconds", "gauge",
               "p99 over events of camera read to the first estimate including it.", [({}, live.get("latency_p99_s", 0.0))])
        metric("fieldrig_live_latency_queue_p99_seconds", "gauge",
               "p99 over events of camera read to the live extractor reading it (the queue's part).",
               [({}, live.get("latency_queue_p99_s", 0.0))])
    return "\n".join(lines) + "\n"


@router.get("/metrics", response_class=PlainTextResponse,
            responses={200: {"content": {"text/plain": {}},
                             "description": "Prometheus text exposition format 0.0.4"}})
def metrics(rig: RigViewDep) -> PlainTextResponse:
    return PlainTextResponse(prometheus_text(rig), media_type="text/plain; version=0.0.4")


@router.get("/", response_class=HTMLResponse, include_in_schema=False)
def live_page() -> HTMLResponse:
    return HTMLResponse(resources.files("fieldrig.service").joinpath("static/live.html").read_text())
