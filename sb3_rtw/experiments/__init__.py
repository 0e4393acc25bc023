"""Experiments: the sb3_rtw library run on rtw_drive's driving scenes (what ``sb3-rtw`` runs).

The library (:mod:`sb3_rtw.grpo`, the policies, rewards, wrappers, stage schedule, recipes, SFT and the generic
TensorBoard callbacks of :mod:`sb3_rtw.tb`) knows nothing of driving; the modules here orchestrate it on
``rtw_drive`` and are, with :mod:`sb3_rtw.cli`, the only part of ``sb3_rtw`` that imports it:

- :mod:`~sb3_rtw.experiments.common`: what every experiment shares: the ``--planner`` choices, the demo's
  network sizes, a training env over a subset of the train split;
- :mod:`~sb3_rtw.experiments.demo`: ``sb3-rtw demo``, SFT -> Run -> Walk with the navtest table and figures
  (:class:`~sb3_rtw.experiments.demo.DemoConfig`, :func:`~sb3_rtw.experiments.demo.run_demo`);
- :mod:`~sb3_rtw.experiments.training`: ``sb3-rtw train``, a recipe configured by a YAML file
  (:func:`~sb3_rtw.experiments.training.train_recipe`);
- :mod:`~sb3_rtw.experiments.evaluation`: NAVSIM-format tables of models on a suite, ``sb3-rtw eval``
  (:func:`~sb3_rtw.experiments.evaluation.evaluate_model`) and the fixed-subset evaluator of the evolution figure;
- :mod:`~sb3_rtw.experiments.plotting`: markdown tables, the stage-evolution figure, bird's-eye panels and the
  sampled-plan images of TensorBoard.

A new experiment (such as a benchmark of the recipes) is one more module here, with its sub-command in
:mod:`sb3_rtw.cli`, which imports an experiment only when its sub-command runs (``common`` and ``plotting``
import ``rtw_drive`` and matplotlib inside their functions, so that the parser and the tables stay light).
"""
