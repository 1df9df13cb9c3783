"""``ftcekf calibrate`` and ``ftcekf static-log``: sensor noise figures from a static log.

Registered on the ``ftcekf`` group of :mod:`cosim.cli.group`; the maths is in
:mod:`cosim.studies.calibrate`.  Bad input -> one line on standard error, exit code 2.
"""
from __future__ import annotations

from pathlib import Path

import click

from cosim.cli.group import main


def _floats3(text: str, what: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3:
        raise ValueError(f"{what} {text!r}: expected three numbers PHI,THETA,PSI [rad]")
    return v


@main.command()
@click.argument("log_file", metavar="LOG.csv", type=click.Path(dir_okay=False))
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False),
              help="Calibration TOML to write (the Allan deviation figure goes next to it, .png).")
@click.option("--start", "t_start", type=float, default=None, help="Start of the static segment [s].")
@click.option("--end", "t_end", type=float, default=None, help="End of the static segment [s].")
@click.option("--attitude", default="0,0,0", show_default=True, metavar="PHI,THETA,PSI",
              help="Attitude during the segment [rad], for the magnetometer's hard-iron offset.")
@click.option("--preset", type=click.Choice(("robust", "paper")), default="robust", show_default=True,
              help="Estimator preset the file completes: its R leaves out the biases that preset's "
                   "states estimate (robust: the gyro's and the magnetometer's).")
def calibrate(log_file, out_file, t_start, t_end, attitude, preset):
    """Noise density, bias instability and bias per axis from a static segment of a sensor
    LOG.csv (the `ftcekf estimate` log format); writes FILE.toml for `--params` and FILE.png."""
    from cosim.studies.calibrate import calibrate as _calibrate, write_calibration
    from cosim.studies.estimate import read_sensor_log
    from cosim.fmi.archive import check_writable_file
    from cosim.flight.results import removed_if_left_empty
    att = _floats3(attitude, "--attitude")
    with removed_if_left_empty(Path(out_file).parent):   # no empty folder left by an error below
        check_writable_file(Path(out_file))            # before seconds of Allan deviations
        log = read_sensor_log(log_file)
        cal = _calibrate(log, t_start, t_end, attitude_rad=att)
        toml_path, png = write_calibration(cal, out_file, preset)
    deg = 57.29577951308232
    for name, fits, bias in (("gyro", cal.gyro, cal.gyro_bias_rad_s),):
        for a, f, b in zip("xyz", fits, bias):
            click.echo(f"{name} {a}: N = {f.noise_density * deg:.4g} deg/s/sqrt(Hz), "
                       f"B = {f.bias_instability * deg:.4g} deg/s, bias = {b * deg:.4g} deg/s")
    for a, f, o in zip("xyz", cal.mag, cal.mag_offset_uT):
        click.echo(f"mag {a}: N = {f.noise_density:.4g} uT/sqrt(Hz), offset = {o:.4g} uT")
    click.echo(f"{log_file}: [{cal.t_start_s:g}, {cal.t_end_s:g}] s, {cal.n_samples} samples -> "
               f"{toml_path}, {png}")


@main.command("static-log")
@click.option("--out", "out_file", required=True, type=click.Path(dir_okay=False), help="Sensor log CSV to write.")
@click.option("--duration", type=float, default=1800.0, show_default=True, help="Length [s].")
@click.option("--noise-profile", type=click.Choice(["paper", "mems", "realistic"]), default="realistic",
              show_default=True, help="Sensors.fmu noise profile.")
@click.option("--seed", type=int, default=1, show_default=True, help="Sensor noise seed (>= 0).")
def static_log_cmd(out_file, duration, noise_profile, seed):
    """Write a static sensor log (vehicle at rest, level) made by Sensors.fmu's sensor core,
    in the `ftcekf estimate` log format: the input of `ftcekf calibrate`."""
    from cosim.studies.calibrate import write_static_log
    from cosim.fmi.archive import check_writable_file
    check_writable_file(Path(out_file))
    p = write_static_log(Path(out_file), duration_s=duration, noise_profile=noise_profile, seed=seed)
    click.echo(f"wrote {p} ({duration:g} s, {noise_profile}, seed {seed})")


__all__ = ["calibrate", "static_log_cmd"]
