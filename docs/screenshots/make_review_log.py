"""Write a short log for the Review screenshot: a simulated sweep with markers and alert edges.

Usage: python docs/screenshots/make_review_log.py OUT.mcap

The simulated grasper holds on the liver phantom's parenchyma, moves over the
tumour, then back. Alert edges come from the real pipeline run over the same
frames; markers are written where a reviewer would want them.
"""

import sys
import time

from devices.log import LogWriter
from feedback.pipeline import Pipeline
from sim.forward import TissueSimulator
from sim.grasp import GraspProfile
from sim.phantoms import load_phantom
from sim.source import generated_block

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
    for i, (_start_s, x_mm, text) in enumerate(SEGMENTS):
        stop_s = SEGMENTS[i + 1][0] if i + 1 < len(SEGMENTS) else DURATION_S
        sim.set_position(x_mm, 12.0)
        first = True
        while frame < stop_s * info.sample_rate_hz:
            block = generated_block(sim, sim.generate(hop), frame, time.monotonic())  # with the jaw gap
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
