"""The console's parts of one instance: loaded files, analysis runs, viewers; set up by the app's lifespan."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import Depends, Request

from server.console.imports import Imports
from server.console.jobs import AnalysisJobs
from server.console.viewer import Viewers
from server.platform import Platform
from server.settings import Settings


class Console:
    def __init__(self, platform: Platform, settings: Settings) -> None:
        self.imports = Imports(platform, settings)
        self.jobs = AnalysisJobs(settings)
        self.viewers = Viewers(platform, settings, self.imports)

    def attach(self, scene: Any) -> None:
        """Hand the scene server's console connections to the viewers (``SceneServer._connect`` looks for them)."""
        if scene is not None and scene.server is not None:
            scene.viewers = self.viewers
            self.viewers.attach(scene.server)

    def stop(self) -> None:
        self.viewers.stop()
        self.jobs.stop()


def get_console(request: Request) -> Console:
    return request.app.state.console  # type: ignore[no-any-return]


ConsoleDep = Annotated[Console, Depends(get_console)]
