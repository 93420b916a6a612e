"""wam.training.task: the dataset helper every dataset-backed task shares (Task.open_dataset)."""

from types import SimpleNamespace

import pytest

from data.features import ACTION, STATE
from data.synthetic import write_synthetic_dataset
from wam.training.task import DatasetConfig, Datasets, Task


class _DataTask(Task):
    name = "data_test"
    DataConfig = DatasetConfig

    def build_model(self):
        raise NotImplementedError

    def build_datasets(self) -> Datasets:
        raise NotImplementedError

    def compute_losses(self, model, batch):
        raise NotImplementedError


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("task") / "ds"
    write_synthetic_dataset(root, [6, 7, 8, 9], size=(16, 16))
    return root


def _task(**data) -> _DataTask:
    return _DataTask(SimpleNamespace(data=DatasetConfig(**data)))


def test_open_dataset_holds_out_the_last_episodes_and_keeps_the_stats_asked_for(dataset):
    task = _task(path=str(dataset), val_episodes=1)
    assert task.norm_stats() is None
    split = task.open_dataset((STATE, ACTION))
    assert (split.train, split.val) == ([0, 1, 2], [3])
    assert set(task.norm_stats()) == {STATE, ACTION}
    assert {STATE, ACTION} <= set(split.stats)
    assert split.stats[STATE] is task.norm_stats()[STATE]
    assert _task(path=str(dataset)).open_dataset((STATE,)).val == []


def test_open_dataset_names_what_is_wrong(dataset, tmp_path):
    with pytest.raises(ValueError, match=r"data.val_episodes=4: .* has only 4 episodes"):
        _task(path=str(dataset), val_episodes=4).open_dataset((STATE,))
    with pytest.raises(KeyError, match=r"no normalisation statistics for \['stage_index'\] in .*ds"):
        _task(path=str(dataset)).open_dataset((STATE, "stage_index"))
    with pytest.raises(ValueError, match="path is required"):
        DatasetConfig()
    with pytest.raises(ValueError, match="val_episodes must be >= 0"):
        DatasetConfig(path="x", val_episodes=-1)
    with pytest.raises(TypeError, match="DataConfig derived from DatasetConfig"):
        _DataTask(SimpleNamespace(data=object())).open_dataset((STATE,))
