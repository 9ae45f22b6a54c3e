"""The rig's dynamics from an FMU (``plant.fmu.file``): the lab's own plant model, run with fmpy.

An FMI 2.0 or 3.0 co-simulation FMU (Simulink, OpenModelica, Dymola, pythonfmu and pythonfmu3
export them) takes the
two motor voltages and gives the angles and rotor speeds. :class:`FmuPlant` steps it once per
integration substep (``plant.integration_rate_hz``), so the actuation delay switches the command
within a control period exactly as on the built-in plant, and :class:`~trms_rt.sim.rig.SimulatedRig`
puts the same sensing on top. Everything wrong with the file — not an FMU, model exchange only,
another FMI version, a mapped variable missing or of the wrong causality, a failed step — is a
:class:`~trms_rt.errors.ConfigError` naming the key and the fix.
"""

from __future__ import annotations

import dataclasses
import shutil
import zipfile
from pathlib import Path
from typing import Any

from trms_rt.config import Config, FmuConfig
from trms_rt.errors import ConfigError, PlantDiverged
from trms_rt.sim.plant import PlantState

INPUTS = ("input_tail", "input_main")
OUTPUTS = ("output_yaw", "output_pitch", "output_tail", "output_main")
STARTS = ("start_yaw", "start_pitch")


def builtin(cfg: Config) -> Config:
    """``cfg`` with the built-in plant model (what the settle planner plans on: an FMU is the rig, not the model)."""
    if not cfg.plant.fmu.file:
        return cfg
    return dataclasses.replace(cfg, plant=dataclasses.replace(cfg.plant, fmu=FmuConfig()))


MAX_DESCRIPTION_BYTES = 64 << 20  # a modelDescription.xml of a large model is a few MB


def _fmi_version(path: Path) -> str:
    """The ``fmiVersion`` of the FMU's modelDescription.xml root, read before fmpy parses the rest."""
    import xml.etree.ElementTree as ET

    try:
        with zipfile.ZipFile(path) as z:
            info = z.getinfo("modelDescription.xml")
            if info.file_size > MAX_DESCRIPTION_BYTES:
                raise ConfigError(f"plant.fmu.file {str(path)!r}: modelDescription.xml of {info.file_size} bytes")
            with z.open(info) as fh:
                for _, elem in ET.iterparse(fh, events=("start",)):
                    return str(elem.get("fmiVersion", ""))
    except KeyError:
        raise ConfigError(f"plant.fmu.file {str(path)!r}: not an FMU (no modelDescription.xml in it)") from None
    except (ET.ParseError, zipfile.BadZipFile, OSError) as exc:
        raise ConfigError(f"plant.fmu.file {str(path)!r}: its modelDescription.xml cannot be read ({exc})") from None
    return ""


def _description(path: Path) -> Any:
    from trms_rt.errors import require_extra

    require_extra("fmpy", "fmu", "plant.fmu.file")
    from fmpy import read_model_description

    if not path.is_file():
        raise ConfigError(
            f"plant.fmu.file {str(path)!r}: no such file; give the path of an .fmu (FMI 2.0 co-simulation)"
        )
    if not zipfile.is_zipfile(path):
        raise ConfigError(f"plant.fmu.file {str(path)!r}: not an FMU (an FMU is a zip file with modelDescription.xml)")
    version = _fmi_version(path)
    if not version.startswith(("2.", "3.")):
        raise ConfigError(
            f"plant.fmu.file {str(path)!r}: FMI {version or '(no fmiVersion)'}; trms-rt runs FMI 2.0 and 3.0 "
            "co-simulation FMUs: export the model as one of them"
        )
    try:
        md = read_model_description(str(path), validate=False)
    except Exception as exc:  # fmpy raises what its XML parser raises
        raise ConfigError(f"plant.fmu.file {str(path)!r}: its modelDescription.xml cannot be read ({exc})") from None
    if md.coSimulation is None:
        raise ConfigError(
            f"plant.fmu.file {str(path)!r}: model exchange only; trms-rt steps co-simulation FMUs (the FMU brings "
            "its solver): export the model as FMI 2.0 or 3.0 co-simulation"
        )
    return md


def _references(md: Any, fmu: FmuConfig, path: Path) -> dict[str, int]:
    """Config key (``input_tail``, …) → value reference, each checked for existence and causality."""
    variables = {v.name: v for v in md.modelVariables}
    want = {**dict.fromkeys(INPUTS, ("input",)), **dict.fromkeys(OUTPUTS, ("output", "local"))}
    want.update(dict.fromkeys(STARTS, ("parameter", "input")))
    refs: dict[str, int] = {}
    for key, causalities in want.items():
        name = getattr(fmu, key)
        if key in STARTS and not name:
            continue
        v = variables.get(name)
        if v is None:
            near = ", ".join(sorted(n for n, x in variables.items() if x.causality in causalities)[:12]) or "none"
            raise ConfigError(
                f"plant.fmu.{key} {name!r}: {path.name} has no such variable; its {'/'.join(causalities)} "
                f"variables: {near}"
            )
        if v.type not in ("Real", "Float64") or v.causality not in causalities:
            raise ConfigError(
                f"plant.fmu.{key} {name!r}: a {v.causality} {v.type} in {path.name}; it must be a Real (FMI 2) or "
                f"Float64 (FMI 3) {' or '.join(causalities)}"
            )
        refs[key] = v.valueReference
    return refs


class FmuPlant:
    """One FMU instance as the rig's dynamics: reset per trial, stepped per substep.

    Parameters
    ----------
    fmu : FmuConfig
        The file and the variable mapping.
    dt_s : float
        The integration substep, s (the FMU's communication step).
    """

    def __init__(self, fmu: FmuConfig, dt_s: float) -> None:
        from fmpy import extract

        path = Path(fmu.file)
        md = _description(path)
        self.refs = _references(md, fmu, path)
        self.name = path.name
        self.dt_s = dt_s
        self.fmi3 = str(md.fmiVersion).startswith("3.")
        self._unzipped = extract(str(path))
        from fmpy.fmi2 import FMU2Slave
        from fmpy.fmi3 import FMU3Slave

        # FMI 3 names its real accessors by width; the rest of the stepping is the same
        slave_class, setter, getter = (
            (FMU3Slave, "setFloat64", "getFloat64") if self.fmi3 else (FMU2Slave, "setReal", "getReal")
        )
        try:
            self.slave: Any = slave_class(
                guid=md.guid,
                unzipDirectory=self._unzipped,
                modelIdentifier=md.coSimulation.modelIdentifier,
                instanceName="trms_rig",
            )
            self.slave.instantiate(loggingOn=False)
            self._set, self._get = getattr(self.slave, setter), getattr(self.slave, getter)
        except Exception as exc:
            shutil.rmtree(self._unzipped, ignore_errors=True)
            raise ConfigError(
                f"plant.fmu.file {str(path)!r}: the FMU does not instantiate on this machine ({exc})"
            ) from None
        self._inputs = [self.refs[k] for k in INPUTS]
        self._outputs = [self.refs[k] for k in OUTPUTS]
        self.t_s = 0.0
        self._initialised = False

    def reset(self, pose_rad: tuple[float, float]) -> PlantState:
        """The FMU re-initialised at rest at ``pose_rad`` (its start parameters set); the state it reports."""
        starts = [(self.refs[k], float(v)) for k, v in zip(STARTS, pose_rad) if k in self.refs]
        try:
            if self._initialised:
                self.slave.reset()
            if self.fmi3:  # FMI 3: tunable parameters are set in initialisation mode
                self.slave.enterInitializationMode(startTime=0.0)
                if starts:
                    self._set([r for r, _ in starts], [v for _, v in starts])
            else:
                self.slave.setupExperiment(startTime=0.0)
                if starts:
                    self._set([r for r, _ in starts], [v for _, v in starts])
                self.slave.enterInitializationMode()
            self.slave.exitInitializationMode()
        except Exception as exc:
            raise ConfigError(f"plant.fmu.file {self.name}: the FMU did not initialise ({exc})") from None
        self._initialised = True
        self.t_s = 0.0
        return self._state(0.0)

    def advance(self, first: tuple[float, float], then: tuple[float, float], substeps: int, switch: int) -> PlantState:
        """``substeps`` FMU steps, the first ``switch`` under ``first`` and the rest under ``then``."""
        t0 = self.t_s
        for k in range(substeps):
            u = first if k < switch else then
            try:
                self._set(self._inputs, [float(u[0]), float(u[1])])
                self.slave.doStep(currentCommunicationPoint=self.t_s, communicationStepSize=self.dt_s)
            except Exception as exc:
                raise PlantDiverged(
                    f"the FMU rig ({self.name}) failed a step at {self.t_s:.4g} s into the trial ({exc}); "
                    "check the model with its own tool, or run the built-in plant (plant.fmu.file: '')"
                ) from None
            self.t_s = t0 + (k + 1) * self.dt_s
        return self._state(self.t_s)

    def _state(self, t_s: float) -> PlantState:
        yaw, pitch, w_tail, w_main = self._get(self._outputs)
        return PlantState(yaw, pitch, 0.0, 0.0, w_tail, w_main, 0.0, 0.0, t_s)  # rates: the FMU reports none

    def close(self) -> None:
        """Free the FMU instance and its unzipped files."""
        try:
            if self._initialised:
                self.slave.terminate()
            self.slave.freeInstance()
        except Exception:  # a model that cannot terminate cleanly still leaves
            pass
        shutil.rmtree(self._unzipped, ignore_errors=True)
