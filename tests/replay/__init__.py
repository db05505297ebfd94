from pathlib import Path

FIXTURE = Path(__file__).resolve().parent / "data" / "sim-default-raw.mcap"
