"""Prints every scalar of the TensorBoard event files in a run directory as JSON
({tag: [[step, value], ...]}), read with TensorBoard's own EventAccumulator."""

import json
import sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

acc = EventAccumulator(sys.argv[1], size_guidance={"scalars": 0})
acc.Reload()
print(
    json.dumps(
        {
            tag: [[s.step, s.value] for s in acc.Scalars(tag)]
            for tag in acc.Tags()["scalars"]
        }
    )
)
