"""Neural egocentric region mapper: one RGB-D view (+ the region classifier's features) →
(2 + C, L, L) ego map split into regions. See docs/mapper.md.

* :mod:`.config` — :class:`MapperConfig` (network), :class:`TrainConfig`, the ablations;
* :mod:`.lift` — depth → ego cells, top-down projection, feature lifting (torch);
* :mod:`.nets` — compact ResNet-18 trunk, UNet encoder/decoder stages;
* :mod:`.model` — :class:`RegionMapperNet`;
* :mod:`.data` — training items, class weights, :class:`MapperLoss`;
* :mod:`.train` — seeded, resumable, data-parallel training;
* :mod:`.evaluate` / :mod:`.experiments` — offline metrics, Tables III/IV;
* :mod:`.checkpoint` — versioned checkpoints; :mod:`.neural` — :class:`NeuralMapper`.
"""

from semreg.mapper.config import ABLATIONS, MapperConfig, TrainConfig, ablation_config
from semreg.mapper.model import RegionMapperNet
from semreg.mapper.neural import NeuralMapper, shipped_mapper_path

__all__ = [
    "ABLATIONS",
    "MapperConfig",
    "NeuralMapper",
    "RegionMapperNet",
    "TrainConfig",
    "ablation_config",
    "shipped_mapper_path",
]
