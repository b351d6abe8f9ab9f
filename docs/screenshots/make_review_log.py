"""Write a short log for the Review screenshot: a simulated sweep with markers and alert edges.

Usage: python docs/screenshots/make_review_log.py OUT.mcap

The simulated grasper holds on the liver phantom's parenchyma, moves over the
tumour, then back. Alert edges come from the real pipeline run over the same
frames; markers are written where a reviewer would want them.
"""

import sys
import time

import numpy as np

from devices.log import LogWriter
from devices.types import FrameBlock
from feedback.pipeline import Pipeline
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import load_phantom

SEGMENTS = ((0.0, 42.0, "start on parenchyma"), (4.0, 22.0, "over the tumour"), (8.0, 40.0, "back on parenchyma"))
DURATION_S = 12.0


def main(out: str) -> None:
    phantom = load_phantom("liver-with-tumour")
    sim = TissueSimulator(phantom, seed=7, position_mm=(SEGMENTS[0][1], 12.0), profile=GraspProfile())
    info = sim.info
    pipeline = Pipeline()
    writer = LogWriter(out, info, source="docs/screenshots/make_review_log.py")
    hop = max(int(info.sample_rate_hz // 20), 1)
    frame = 0
    us_per_frame = 1e6 / info.sample_rate_hz
    for i, (_start_s, x_mm, text) in enumerate(SEGMENTS):
        stop_s = SEGMENTS[i + 1][0] if i + 1 < len(SEGMENTS) else DURATION_S
        sim.set_position(x_mm, 12.0)
        first = True
        while frame < stop_s * info.sample_rate_hz:
            seq = np.arange(frame, frame + hop, dtype=np.uint32)
            dev_us = np.round(seq * us_per_frame).astype(np.uint64)
            block = FrameBlock(info, sim.generate(hop), seq, dev_us, np.full(hop, time.monotonic()))
            writer.write_block(block)
            if first:
                writer.write_event("marker", text)
                first = False
            for m in pipeline.process(block):
                for edge in m.edges:
                    writer.write_event("alert", edge.message, **edge.event_data())
            frame += hop
    writer.close(None, reason="finished")


if __name__ == "__main__":
    main(sys.argv[1])
