from pathlib import Path

FIXTURE = Path(__file__).resolve().parent / "data" / "sim-default-raw.mcap"
PTU_FIXTURE = Path(__file__).resolve().parent / "data" / "ptu-emulated.mcap"
