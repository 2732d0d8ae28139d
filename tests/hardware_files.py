"""Parameter files with a chosen [hardware] table, for the export tests (the shipped plant, `params --template`)."""
from pathlib import Path

from enuvo_gen.params_cmd import parameter_template

#: Ideal sensors: no noise, no bias, a fine encoder, no delay (the 1 A driver and the 1 kHz rate stay).
IDEAL = {"tilt_noise": "0.0", "tilt_bias": "0.0", "gyro_noise": "0.0", "gyro_bias": "0.0",
         "encoder_counts": "10000000", "delay": "0"}


def robot_with_hardware(folder: Path, name: str = "robot.toml", **changes: str) -> Path:
    """The template with the named [hardware] keys set (each key's line replaced); the file's Path."""
    lines = parameter_template().splitlines()
    for key, value in changes.items():
        hits = [j for j, ln in enumerate(lines) if ln.startswith(f"{key} ")]
        assert len(hits) == 1, key
        lines[hits[0]] = f"{key} = {value}"
    path = Path(folder) / name
    path.write_text("\n".join(lines) + "\n")
    return path


def ideal_robot(folder: Path) -> Path:
    """The shipped robot with ideal sensors (:data:`IDEAL`)."""
    return robot_with_hardware(folder, "ideal_robot.toml", **IDEAL)
