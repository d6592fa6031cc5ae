"""Evaluation: the paper's experiments as benchmark suites, baselines, metrics and reports."""

from .benchmark import ANGLES, BY_NAME, SUITES, WHOLE_FRAGMENTS, WHOLE_FRAMES, Case, make_cases, run_speed, run_suite
from .methods import DEFAULT_METHODS, METHODS
from .metrics import modified_chamfer, rotation_errors, summarize, translation_errors
from .report import format_quoted, format_speed, format_suite, plot_suite, results_page, write_json

__all__ = [
    "ANGLES",
    "SUITES",
    "WHOLE_FRAGMENTS",
    "WHOLE_FRAMES",
    "BY_NAME",
    "Case",
    "make_cases",
    "run_suite",
    "run_speed",
    "format_speed",
    "DEFAULT_METHODS",
    "METHODS",
    "modified_chamfer",
    "rotation_errors",
    "summarize",
    "translation_errors",
    "format_quoted",
    "format_suite",
    "plot_suite",
    "results_page",
    "write_json",
]
