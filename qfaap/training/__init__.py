"""Training a grasp network of the zoo.

    config  TrainConfig: the ``train-model`` settings (importable without torch)
    loop    the training loop for CPU, one GPU and DistributedDataParallel
    mix     the training set: the main dataset's training split and the ``mix`` sources'

``from qfaap.training import train, TrainConfig`` is the face (the names load on first use).
"""

from .._faces import lazy_face

_EXPORTS = {**dict.fromkeys(["TrainConfig", "epoch_lr", "validate_config"], ".config"),
            **dict.fromkeys(["train", "setup_training", "train_step", "seed_everything"], ".loop")}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_face(__name__, _EXPORTS)
