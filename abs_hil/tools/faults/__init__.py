"""The fault campaign behind ``abs-hil faults``, in parts: the cases and the campaign's
settings (cases.py), the orchestration of the nodes as processes (campaign.py), the nodes'
summaries as typed records (summaries.py), the verdicts on them (checks.py) and the row of
the fault matrix (matrix.py)."""

from abs_hil.tools.faults.campaign import (
    CampaignError,
    bus_witness,
    campaign_plant,
    campaign_service,
    controller_command,
    plant_command,
    run_case,
)
from abs_hil.tools.faults.cases import CASE_NAMES, CASES, CampaignConfig, FaultCase
from abs_hil.tools.faults.checks import FLOOD_HZ, clean_run_faults, is_flood, replay_premise_broken, timing_misses
from abs_hil.tools.faults.summaries import CaseEvidence, ControllerReport, PlantReport, ThirdNodeReport

__all__ = [
    "CASES",
    "CASE_NAMES",
    "FLOOD_HZ",
    "CampaignConfig",
    "CampaignError",
    "CaseEvidence",
    "ControllerReport",
    "FaultCase",
    "PlantReport",
    "ThirdNodeReport",
    "bus_witness",
    "campaign_plant",
    "campaign_service",
    "clean_run_faults",
    "controller_command",
    "is_flood",
    "plant_command",
    "replay_premise_broken",
    "run_case",
    "timing_misses",
]
