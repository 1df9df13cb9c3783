"""Gyroscope fault detector settings (section 3.2.2, :class:`DetectorConfig`) and the
sensor-profile defaults of every windowed test (:func:`resolve_profile_tests`)."""
from __future__ import annotations

from dataclasses import dataclass

from estimator_fmu.config_checks import ConfigError, _check_windowed_test, _choice, _finite, _positive

DETECTOR_MODES = ("nis", "paper")
PAPER_W_SOURCES = ("measurement", "predicted")


#: NIS calibration [s] after arming for the sensor profiles other than "paper" (whose true
#: noise is Table 5's R: there the plain chi-square quantiles hold and the paper reproduces).
PROFILE_CALIBRATION_S = 20.0


def resolve_profile_tests(cfg, sensor: str, noise_profile: str):
    """``cfg`` (DetectorConfig or SensorTestConfig of ``sensor``) with its None fields
    (lsb, noise_std, calibration_s, saturation) taken from the sensor profile ``noise_profile``:
    the profile's quantization step and white noise std of that sensor (GPS: not
    quantized), its saturation (the gyro's range; none for the others), and
    :data:`PROFILE_CALIBRATION_S` for profiles other than "paper".
    An unknown profile name (a custom sensor) gives 0 everywhere."""
    from dataclasses import replace
    from sensors_fmu.models import NOISE_PROFILES
    p = NOISE_PROFILES.get(noise_profile)
    lsb, std, sat = 0.0, 0.0, 0.0
    if p is not None and sensor == "gyro":
        lsb, std, sat = p.gyro_lsb_rad_s, p.sigma_gyro_rad_s, p.gyro_range_rad_s
    elif p is not None and sensor == "mag":
        lsb, std = p.mag_lsb_uT, p.sigma_mag_uT
    cal = PROFILE_CALIBRATION_S if p is not None and noise_profile != "paper" else 0.0
    return replace(cfg, lsb=lsb if cfg.lsb is None else cfg.lsb,
                   noise_std=std if cfg.noise_std is None else cfg.noise_std,
                   calibration_s=cal if cfg.calibration_s is None else cfg.calibration_s,
                   saturation=sat if cfg.saturation is None else cfg.saturation)



@dataclass(frozen=True)
class DetectorConfig:
    """Gyroscope fault detector settings (section 3.2.2 and the NIS default).

    Parameters
    ----------
    mode : {"nis", "paper"}
        "nis" (default): two-sided windowed chi-square test of the normalized
        innovation squared of the gyro channels plus a stuck-output check.
        "paper": the printed likelihood of eqs. (45)-(48).
    window : int
        NIS window length N [samples]; the window sum is chi2(3N) under H0.
    pfa_upper : float
        False-alarm probability of the upper-tail test per evaluation, in (0, 0.5).
    pfa_lower : float
        False-alarm probability of the lower-tail ("variance collapse") test, in
        [0, 0.5); 0 disables it.  Meaningful only when R2 is the true gyro noise
        variance (a deliberately inflated R2 makes NIS small on a healthy gyro).
    stuck_count : int
        A gyro axis repeating a bit-identical reading ``stuck_count`` times in a
        row fails the test; 0 disables the check.  Must be >= 2 otherwise.
    persistence : int
        Consecutive failing tests needed to declare the fault (>= 1).
    arming_delay_s : float
        No test is evaluated before this time [s] (start-up convergence from X0).
    lsb : float or None
        Quantization step of the readings [the sensor's unit]; 0 = not quantized; None =
        the sensor profile's (:func:`resolve_profile_tests`).  With
        ``lsb`` > 0 the stuck check fails a run of identical codes only as long as a
        healthy sensor with ``noise_std`` reaches with probability ``stuck_pfa`` per
        sample (estimator_fmu.calibration): ``stuck_count`` is then a lower bound.
    noise_std : float or None
        White noise std of one reading [the sensor's unit] (the stuck check's noise-to-LSB
        ratio); None = the sensor profile's.
    stuck_pfa : float
        Per-sample false-alarm probability of the quantization-aware stuck check, in (0, 0.5).
    saturation : float or None
        Output range of the sensor [the sensor's unit]: a reading at or beyond +-saturation
        is the sensor's clip, and a run of them is no stuck output (a gyro past its
        range repeats the clip value bit for bit); 0 = no saturation; None = the sensor
        profile's (the gyro's range, :func:`resolve_profile_tests`).
    calibration_s : float
        NIS calibration [s]: the window thresholds are fitted to the NIS measured over
        this long after arming (estimator_fmu.calibration; the NIS tests arm at its end,
        the stuck and non-finite checks at arming); 0 = off (plain chi-square quantiles);
        None = :data:`PROFILE_CALIBRATION_S` for a sensor profile other than "paper", else 0.
    calibration_spread : bool
        With a calibration: also measure the spread of the sums of ``window`` successive
        NIS samples over it, and widen the window thresholds to it when it exceeds what the
        samples' lag-1 correlation predicts (estimator_fmu.calibration.NisCalibration).
        False: the lag-1 (AR(1)) model alone, as before.
    rho : float
        Penalty rho of eq. (46) (paper mode), > 0.
    mu : float
        Threshold mu of eq. (48) (paper mode), > 0.
    paper_w_source : {"measurement", "predicted"}
        What enters eq. (46) as w: the gyro reading ("measurement", the reading
        under which a likelihood rising on a fault makes sense) or the predicted
        gyro output h_gyro(X_bar) (the text's "predicted angular rate").
    """

    mode: str = "nis"
    window: int = 50
    # Defaults chosen on campaigns (docs/campaigns.md): at pfa 1e-6 the window-mean NIS
    # tails gave 4 false alarms in 1000 nominal 200 s helix flights, at 1e-7 and below 0;
    # stuck_count 3 with persistence 3 declares a zero or stuck gyro 0.03-0.04 s after
    # the onset (10 gave 0.10-0.11 s).
    pfa_upper: float = 1.0e-8
    pfa_lower: float = 1.0e-8
    stuck_count: int = 3
    persistence: int = 3
    lsb: float | None = None
    noise_std: float | None = None
    stuck_pfa: float = 1.0e-9
    calibration_s: float | None = None
    saturation: float | None = None
    calibration_spread: bool = False
    arming_delay_s: float = 5.0
    rho: float = 0.011
    mu: float = 3.08125
    paper_w_source: str = "measurement"

    def __post_init__(self) -> None:
        _choice("mode", self.mode, DETECTOR_MODES)
        _choice("paper_w_source", self.paper_w_source, PAPER_W_SOURCES)
        _check_windowed_test(self)
        ad = _finite("arming_delay_s", self.arming_delay_s)
        if ad < 0.0:
            raise ConfigError("arming_delay_s", f"must be >= 0 s, got {ad!r}")
        object.__setattr__(self, "arming_delay_s", ad)
        object.__setattr__(self, "rho", _positive("rho", self.rho))
        object.__setattr__(self, "mu", _positive("mu", self.mu))
