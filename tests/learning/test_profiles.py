import pytest

from verigan._errors import InputError
from verigan.learning.profiles import PROFILES, GanConfig, get_profile


def test_paper_profile_is_table_one():
    gan = PROFILES["paper"].gan
    assert (gan.batch_size, gan.lr, gan.epochs) == (256, 7e-4, 750)
    assert (gan.g_channels, gan.d_width, gan.betas, gan.orthogonal_reg) == (512, 64, (0.5, 0.99), 1e-4)
    distill = PROFILES["paper"].distill
    assert (distill.hidden, distill.lr, distill.lam) == ((256,) * 4, 1e-3, 7e-3)


def test_every_profile_keeps_the_architectures():
    for profile in PROFILES.values():
        if profile.name != "smoke":
            assert profile.controller.hidden == (16, 8, 8)
            assert profile.distill.hidden == (256,) * 4


def test_unknown_profile_names_the_choices():
    with pytest.raises(InputError, match="paper, cpu"):
        get_profile("gpu")


def test_overrides_replace_a_stage():
    assert get_profile("cpu", gan=GanConfig(epochs=1)).gan.epochs == 1
