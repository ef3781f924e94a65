"""binpick.picking: the Picker, the paper's pick loop with iterative visual recognition.

    picker = Picker.from_config(cfg, part, model=forest)    # naive policy when model is None
    record = picker.pick_once(sensor, robot)               # faces.Sensor, faces.Robot
    round_ = picker.plan(frame)                            # one planning round, nothing executed

See :mod:`binpick.picking.picker` for the order of the stages.
"""

from binpick.picking.picker import Picker
from binpick.picking.records import PickRecord, PlanRound, PushRecord, ViewRecord

__all__ = ["PickRecord", "Picker", "PlanRound", "PushRecord", "ViewRecord"]
