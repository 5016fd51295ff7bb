"""Outcome categories of one test simulation (``docs/model.md``, section "Success test").

=================  ==============================================================
outcome            meaning
=================  ==============================================================
success            pressed stage 2 longer than ``simulation.success_hold``
no_contact         never touched a wall
stage1_only        pressed stage 1 only, never entered the recess
recess_no_hold     entered the recess without steady contact on its floor
blown_up           the integrator diverged (a bug or a too stiff wall)
=================  ==============================================================
"""

from __future__ import annotations

OUTCOMES = ("success", "no_contact", "stage1_only", "recess_no_hold", "blown_up")
OUTCOME_TEXT = {
    "success": "success",
    "no_contact": "never touched a wall",
    "stage1_only": "pressed stage 1 only",
    "recess_no_hold": "entered the recess without steady contact",
    "blown_up": "simulation blew up",
}


def classify(*, blown_up: bool, success: bool, recess: bool, contact: bool) -> str:
    """The outcome of a run from what happened in it; the first that applies wins:
    blown_up, success, recess_no_hold, stage1_only, no_contact."""
    if blown_up:
        return "blown_up"
    if success:
        return "success"
    if recess:
        return "recess_no_hold"
    if contact:
        return "stage1_only"
    return "no_contact"
