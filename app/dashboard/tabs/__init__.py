"""The tabs of a browser's controls panel, one module each (see :class:`~app.dashboard.tabs.base.Tab`).

To add a tab: write ``app/dashboard/tabs/NAME.py`` with a ``Tab`` subclass and append it to
:data:`TABS`. The session builds them in this order, inside one tab group under Playback.
"""
from __future__ import annotations

from app.dashboard.tabs.base import Tab
from app.dashboard.tabs.drive import DriveTab
from app.dashboard.tabs.runs import RunsTab
from app.dashboard.tabs.scenario import ScenarioTab
from app.dashboard.tabs.study import StudyTab

TABS: list[type[Tab]] = [ScenarioTab, RunsTab, DriveTab, StudyTab]

__all__ = ["TABS", "Tab", "ScenarioTab", "RunsTab", "DriveTab", "StudyTab"]
