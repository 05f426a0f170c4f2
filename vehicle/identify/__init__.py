"""Learning from measured data: find what the simulation gets wrong, name the cause, extend the model.

Stages, one module each (DESIGN.md roadmap step 6):

- `replay`: measured logs -> drives; every drive and every candidate model of every drive is an env of one
  batched plant run (per-env parameters), predictions recorded on each drive's own time grid.
- `diagnose`: residuals of every predicted signal: bias, whiteness (Ljung-Box), cross-correlation with
  inputs and states (circular-shift surrogates), where in the drive the error lives.
- `library`: named candidate extensions, each a parameter of the one plant model, an input transform or
  a measured-signal (sensor) transform, with meaning, bounds and source.
- `fit`: bounded least squares (scipy), cross-validation by drive, one-standard-error rule, paired
  bootstrap over drives, forward selection, not-separable flags, confidence intervals.
- `report`: Markdown report with plots and the extended preset TOML.
- `pipeline.calibrate`: the stages in order (`calibrate_many`: several independent sets of logs, their
  screening runs batched; `calibrate_stages`: target after target, e.g. the road load on the motor torque,
  then the electric side on the battery energy); `cli` adds `regen calibrate`.
"""

__all__ = ["CalibrationResult", "calibrate", "calibrate_many", "calibrate_stages", "stages_json"]


def __getattr__(name: str):
    # lazy: the command line imports vehicle.identify.cli for its options without scipy and statsmodels
    if name in __all__:
        from . import pipeline

        return getattr(pipeline, name)
    raise AttributeError(name)
