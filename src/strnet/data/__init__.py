"""GNM trajectory data: dataset, splits, converters (RECON HDF5, ROS 1/2 bags), validation, caches.

docs/design.md ("Data and labels") describes the format and the sampling rule. Public names are imported lazily so
`import strnet.data` stays light; heavy readers (h5py, rosbags, matplotlib) load only in the
converter or plotting function that needs them.

    from strnet.data import DatasetConfig, SamplingConfig, GNMDataset, build_datasets
"""

from __future__ import annotations

from strnet.lazy import lazy_getattr

_LAZY = {
    "SamplingConfig": "strnet.data.config",
    "DatasetConfig": "strnet.data.config",
    "datasets_from_training_config": "strnet.data.config",
    "load_data_config": "strnet.data.config",
    "action_stats": "strnet.data.config",
    "GNMDataset": "strnet.data.dataset",
    "DatasetMixture": "strnet.data.dataset",
    "WeightedDatasetSampler": "strnet.data.dataset",
    "build_datasets": "strnet.data.dataset",
    "preprocess_image": "strnet.data.image",
    "load_frame": "strnet.data.image",
    "frames_to_tensor": "strnet.data.image",
    "read_poses": "strnet.data.trajectory",
    "write_trajectory": "strnet.data.trajectory",
    "list_trajectories": "strnet.data.trajectory",
    "read_split": "strnet.data.splits",
    "write_split": "strnet.data.splits",
    "convert_recon": "strnet.data.recon",
    "convert_bags": "strnet.data.rosbag",
    "check_dataset": "strnet.data.check",
}

__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr(__name__, _LAZY)
