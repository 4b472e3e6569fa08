from pathlib import Path

import pytest

from evennicer.config import load_config
from evennicer.config.loader import _source, dump_yaml, inherit_chain, load_raw
from evennicer.errors import ConfigError


def write(p, text):
    p.write_text(text)
    return p


def test_inherit_merges_key_by_key_and_replaces_lists(tmp_path):
    write(tmp_path / "base.yaml", "tracking:\n  iters: 7\n  lr: 0.5\nevents:\n  kernel_sizes: [9, 5]\n")
    child = write(tmp_path / "child.yaml",
                  "inherit_from: base.yaml\ntracking:\n  iters: 3\nevents:\n  kernel_sizes: [15]\n")
    cfg = load_config(child)
    assert cfg.tracking.iters == 3
    assert cfg.tracking.lr == 0.5
    assert cfg.events.kernel_sizes == [15]
    assert cfg.mapping.iters == 60  # dataclass default


def test_inherit_from_a_bundled_preset_by_name_and_the_neighbour_wins(tmp_path):
    """The README's guide: a user file may inherit a bundled preset by its name."""
    mine = write(tmp_path / "my.yaml", "inherit_from: tum/cpu_evennicer_tau3.yaml\n"
                 "data: {path: /data/myseq}\n")
    cfg = load_config(mine)
    assert cfg.events.enabled and cfg.events.rgbd_every == 3 and cfg.camera.resize == [240, 320]
    assert cfg.data.path == "/data/myseq"
    (tmp_path / "tum").mkdir()
    write(tmp_path / "tum" / "cpu_evennicer_tau3.yaml", "tracking: {iters: 4}\n")
    assert load_config(mine).tracking.iters == 4  # the file beside it wins
    assert inherit_chain(mine) == [mine.resolve(), (tmp_path / "tum" / "cpu_evennicer_tau3.yaml")
                                   .resolve()]
    bad = write(tmp_path / "bad.yaml", "inherit_from: tum/nope.yaml\n")
    with pytest.raises(ConfigError, match="nor a bundled config"):
        load_config(bad)


def test_inherit_from_a_list_later_parents_win(tmp_path):
    """``inherit_from: [a, b]``: b over a, the file over both; errors still name the file that set
    the key. The event presets are used this way: ``[scene.yaml, events/paper.yaml]``."""
    write(tmp_path / "a.yaml", "inherit_from: base.yaml\ntracking: {iters: 5, lr: 0.5}\n")
    write(tmp_path / "base.yaml", "tracking: {pixels: 77}\nmapping: {window: 1}\n")
    write(tmp_path / "b.yaml", "tracking: {iters: 6}\n")
    mine = write(tmp_path / "mine.yaml", "inherit_from: [a.yaml, b.yaml]\nmapping: {iters: 9}\n")
    data, prov = load_raw(mine)
    assert data["tracking"] == {"pixels": 77, "iters": 6, "lr": 0.5} and data["mapping"]["iters"] == 9
    src = {k: Path(_source(prov, f"tracking.{k}")).name for k in data["tracking"]}
    assert src == {"pixels": "base.yaml", "iters": "b.yaml", "lr": "a.yaml"}
    assert inherit_chain(mine) == [(tmp_path / n).resolve()
                                   for n in ("mine.yaml", "a.yaml", "base.yaml", "b.yaml")]
    with pytest.raises(ConfigError, match=r"base\.yaml: mapping\.window"):
        load_config(mine)
    paper = write(tmp_path / "paper.yaml", "inherit_from: [synthetic/evennicer_tau5.yaml, "
                  "events/paper.yaml]\n")
    cfg = load_config(paper)
    assert (cfg.events.loss, cfg.events.rgbd_every, cfg.events.kernel_sizes) == ("dense", 5, [9])


def test_set_override_and_int_for_float(tmp_path):
    cfg = load_config(None, ["tracking.iters=20", "tracking.lr=1", "grid.bound=[[0,1],[0,1],[0,1]]"])
    assert cfg.tracking.iters == 20
    assert isinstance(cfg.tracking.lr, float)
    assert cfg.grid.bound == [[0.0, 1.0], [0.0, 1.0], [0.0, 1.0]]


@pytest.mark.parametrize("text, needle", [
    ("tracking:\n  iterz: 3\n", "tracking.iterz: unknown key"),
    ("tracking:\n  iters: three\n", "tracking.iters: expected int"),
    ("tracking:\n  iters: -1\n", "tracking.iters: expected a value >= 0"),
    ("events:\n  loss: fancy\n", "events.loss: expected one of dense, sparse"),
    ("events:\n  mode: paper\n", "events.mode: removed; inherit the preset instead"),
    ("tracking: 3\n", "tracking: expected a mapping"),
])
def test_bad_values_name_file_and_key(tmp_path, text, needle):
    p = write(tmp_path / "bad.yaml", text)
    with pytest.raises(ConfigError) as e:
        load_config(p)
    msg = str(e.value)
    assert needle in msg
    assert str(p.name) in msg
    assert "\n" not in msg


def test_error_names_the_parent_file_that_set_the_key(tmp_path):
    write(tmp_path / "base.yaml", "mapping:\n  window: 1\n")
    child = write(tmp_path / "child.yaml", "inherit_from: base.yaml\n")
    with pytest.raises(ConfigError, match=r"base\.yaml: mapping\.window"):
        load_config(child)


def test_set_error_mentions_set():
    with pytest.raises(ConfigError, match="--set: tracking.iters"):
        load_config(None, ["tracking.iters=x"])


def test_cycle_and_missing_parent(tmp_path):
    write(tmp_path / "a.yaml", "inherit_from: b.yaml\n")
    write(tmp_path / "b.yaml", "inherit_from: a.yaml\n")
    with pytest.raises(ConfigError, match="cycle"):
        load_raw(tmp_path / "a.yaml")
    write(tmp_path / "c.yaml", "inherit_from: nothere.yaml\n")
    with pytest.raises(ConfigError, match="no such file"):
        load_raw(tmp_path / "c.yaml")


def test_resolved_config_round_trips(tmp_path):
    cfg = load_config(None, ["tracking.iters=4", "events.enabled=true"])
    p = write(tmp_path / "resolved.yaml", dump_yaml(cfg))
    again = load_config(p)
    assert again == cfg


def test_bundled_configs_all_load():
    from evennicer.config.loader import BUNDLED

    names = sorted(p for p in BUNDLED.rglob("*.yaml") if p.parent.name != "bench")  # bench/: suites
    assert names
    for p in names:
        load_config(p)


def _leaf_fields(cls, prefix=""):
    import dataclasses

    for f in dataclasses.fields(cls):
        sub = f.default_factory if f.default_factory is not dataclasses.MISSING else None
        if sub is not None and dataclasses.is_dataclass(sub):
            yield from _leaf_fields(sub, prefix + f.name + ".")
        else:
            yield prefix + f.name, f


def test_every_config_key_has_a_one_line_doc():
    from evennicer.config.schema import Config

    keys = dict(_leaf_fields(Config))
    assert len(keys) > 100  # the walk reached every section
    undocumented = [k for k, f in keys.items() if not f.metadata.get("doc", "").strip()]
    assert not undocumented, f"config keys without a doc in schema.py: {undocumented}"
    multi_line = [k for k, f in keys.items() if "\n" in f.metadata["doc"]]
    assert not multi_line, f"docs on more than one line: {multi_line}"


def test_deleted_keys_are_rejected():
    """Keys nothing read, or that measurements rejected, were deleted; a file that still sets one
    stops with a one-line error."""
    for key in ("output.plots=true", "decoders.pos_embedding=fourier", "tracking.gt_camera=true",
                "tracking.parametrization=se3", "tracking.best_pose_metric=residual",
                "events.motion_prior=0.01", "events.sparse_event_fraction=0.5"):
        with pytest.raises(ConfigError, match="unknown key"):
            load_config(None, [key])

