"""The drive's patch loop lowers the RMS tip deflection of both beams (n = 1, a short drive)."""

import twfbip_jax as tj
from experiments.drive_damping import drive_tip_rms
from twfbip_jax.inputs.scenarios import DriveCommand

OPTIONS = tj.SolverOptions(rtol=1e-7, atol=1e-9)


def test_patch_loop_lowers_the_tip_rms_during_a_drive(paper1):
    # The speed ramp at 0 s and the turn's at 1 s both bend the beams; one compile serves both loops.
    rows = drive_tip_rms(paper1, DriveCommand(speed=0.3, yaw_rate=0.5, turn_at=1.0), t1=2.0, n_samples=201,
                         options=OPTIONS)
    off, on = rows["motors"], rows["motors + patches"]
    assert not off["fell"] and not on["fell"]
    assert off["peak_piezo_V"] == 0.0 and 0.0 < on["peak_piezo_V"] < 100.0
    for j in range(2):
        assert on["tip_rms_m"][j] < 0.5 * off["tip_rms_m"][j], rows
    assert abs(on["heading_rad"] / off["heading_rad"] - 1) < 0.05  # the same drive
