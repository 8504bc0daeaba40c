"""A live browser view of a run log (a palpation session, a calibration campaign or a
survey).

* :mod:`hw.view.state`: :class:`LogFollower` (the log re-read through
  :func:`hw.runlog.read_log` when its files change) and the page's JSON state;
* :mod:`hw.view.survey`: a survey's state, its P(nodule) map replayed from the logged
  sweeps through the survey belief (:class:`SurveyReplay`);
* :mod:`hw.view.signal`: the last sweep's force, Savitzky-Golay curve, ALS baseline, P3
  window, peak and tactile map, from :mod:`jaxpalp.signal`'s pieces;
* :mod:`hw.view.server`: :class:`ViewServer`, the standard library's HTTP server on
  127.0.0.1 serving the page (``static/``: HTML, CSS and a script that draws SVG; no
  remote asset) and its JSON routes.

``jaxpalp view LOGDIR`` and ``jaxpalp palpate --view`` serve it (docs/view.md). Importing
this package loads neither JAX nor the signal pipeline; the first signal request (or a
survey's map) does.
"""

from .server import DEFAULT_PORT, ViewServer
from .state import LogFollower, Snapshot, calibration_state, session_state, state
from .survey import SurveyReplay, survey_state

__all__ = ["DEFAULT_PORT", "LogFollower", "Snapshot", "SurveyReplay", "ViewServer",
           "calibration_state", "session_state", "state", "survey_state"]
