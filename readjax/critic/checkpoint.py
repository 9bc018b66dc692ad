"""The critic's orbax checkpoints: the training state under DIR/checkpoints (what a stopped run
resumes from) and the final params of the scoring bundle under DIR/params."""

from __future__ import annotations

import os
from pathlib import Path

import jax


def string_keys(tree):
    """Orbax wants string keys; NNX pure dicts of layer lists use ints."""
    return {str(k): string_keys(v) for k, v in tree.items()} if isinstance(tree, dict) else tree


def integer_keys(tree):
    return {(int(k) if isinstance(k, str) and k.isdigit() else k): integer_keys(v) for k, v in tree.items()} \
        if isinstance(tree, dict) else tree


def _abstract(tree):
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), tree)


class TrainCheckpoints:
    """Orbax checkpoints of a train state (params, optimizer, key, step: `train.TrainState`) under
    `dir/checkpoints`, the newest two kept. A step holds the state (item "state") and, when given,
    the model selection made up to it (items "selection", its JSON record, and "best", the best
    params): one orbax step, written and committed as one unit. A step written before the
    checkpoints held the selection has the state alone, as orbax's single item "default"."""

    def __init__(self, directory: str | os.PathLike):
        import orbax.checkpoint as ocp
        self._ocp = ocp
        self.root = Path(directory).absolute() / "checkpoints"
        self.mngr = ocp.CheckpointManager(self.root, options=ocp.CheckpointManagerOptions(max_to_keep=2))

    @staticmethod
    def _to_tree(state):
        return {"params": string_keys(state.params), "opt_state": state.opt_state,
                "key": jax.random.key_data(state.key), "step": state.step}

    def save(self, state, selection: tuple[dict, dict] | None = None) -> None:
        """The state, with `selection` = (record, best params tree) in the same step when given."""
        a = self._ocp.args
        items = {"state": a.StandardSave(self._to_tree(state))}
        if selection is not None:
            items.update(selection=a.JsonSave(selection[0]), best=a.StandardSave(string_keys(jax.device_get(selection[1]))))
        self.mngr.save(int(state.step), args=a.Composite(**items))
        self.mngr.wait_until_finished()

    def _has(self, step: int, item: str) -> bool:
        return (self.root / str(step) / item).is_dir()

    def latest(self) -> int | None:
        return self.mngr.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.mngr.all_steps())

    def restore(self, template):
        """The newest checkpoint, as a state of `template`'s type and shapes."""
        step, a = self.latest(), self._ocp.args
        want = a.StandardRestore(_abstract(self._to_tree(template)))
        tree = (self.mngr.restore(step, args=a.Composite(state=want))["state"] if self._has(step, "state")
                else self.mngr.restore(step, args=want))
        return template.replace(params=integer_keys(tree["params"]), opt_state=tree["opt_state"],
                                key=jax.random.wrap_key_data(tree["key"]), step=tree["step"])

    def restore_selection(self, step: int, template) -> tuple[dict, dict] | None:
        """(record, best params) saved in the checkpoint of `step` (`template`: the params tree's
        structure and shapes), or None when that step holds no selection."""
        if not (self._has(step, "selection") and self._has(step, "best")):
            return None
        a = self._ocp.args
        got = self.mngr.restore(step, args=a.Composite(selection=a.JsonRestore(),
                                                        best=a.StandardRestore(_abstract(string_keys(template)))))
        return got["selection"], integer_keys(got["best"])

    def close(self):
        self.mngr.close()


def save_params(path: str | os.PathLike, params) -> None:
    """`params` (a pytree of arrays) as one orbax checkpoint at `path`, replacing any there."""
    import orbax.checkpoint as ocp
    with ocp.StandardCheckpointer() as ck:
        ck.save(Path(path).absolute(), string_keys(jax.device_get(params)), force=True)


def load_params(path: str | os.PathLike, template):
    """The params saved at `path`, with the structure, shapes and dtypes of `template`."""
    import orbax.checkpoint as ocp
    with ocp.StandardCheckpointer() as ck:
        return integer_keys(ck.restore(Path(path).absolute(), _abstract(string_keys(template))))
