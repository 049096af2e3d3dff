from dataclasses import dataclass, field

import pytest

from radiomap.config import config_from_dict, config_to_dict, dump_configs, load_config, register_config


@register_config("_test_inner")
@dataclass
class Inner:
    eps_m: float = 3.0
    min_points: int = 5


@register_config("_test_outer")
@dataclass
class Outer:
    name: str = "x"
    sizes: tuple = (1, 2)
    inner: Inner = field(default_factory=Inner)


def test_round_trip_through_toml(tmp_path):
    cfg = Outer(name="y", sizes=(3, 4), inner=Inner(eps_m=2.5))
    import tomli_w

    (tmp_path / "c.toml").write_text(tomli_w.dumps({"_test_outer": config_to_dict(cfg)}))
    assert load_config(Outer, tmp_path / "c.toml") == cfg


def test_unknown_key_is_an_error():
    with pytest.raises(ValueError, match=r"unknown keys \['epsilon'\]"):
        config_from_dict(Inner, {"epsilon": 1.0})
    with pytest.raises(ValueError, match=r"cfg.inner: unknown keys \['x'\]"):
        config_from_dict(Outer, {"inner": {"x": 1}}, "cfg")


def test_int_promoted_to_float_and_missing_file(tmp_path):
    assert config_from_dict(Inner, {"eps_m": 2}).eps_m == 2.0
    with pytest.raises(ValueError, match="config file not found"):
        load_config(Inner, tmp_path / "none.toml")
    (tmp_path / "bad.toml").write_text("[x\n")
    with pytest.raises(ValueError, match="malformed TOML"):
        load_config(Inner, tmp_path / "bad.toml")


def test_dump_lists_sections():
    text = dump_configs(["_test_inner"])
    assert "[_test_inner]" in text and "eps_m = 3.0" in text
    with pytest.raises(ValueError, match="unknown config sections"):
        dump_configs(["nope"])
