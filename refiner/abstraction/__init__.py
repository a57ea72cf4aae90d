"""The abstraction module: learned dense descriptors (paper Sec. III) and the two pipelines (Sec. V).

Public surface: :class:`DescriptorNet`, :class:`LearnedAbstraction` (RGB -> A_O), :class:`RenderAbstraction`
(render-abstraction ``abstract_render``), :func:`color_meshes`, :func:`load_fused_features`.
"""

from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.pipelines import (
    LearnedAbstraction,
    RenderAbstraction,
    color_meshes,
    load_fused_features,
    save_fused,
)

__all__ = [
    "DescriptorNet",
    "LearnedAbstraction",
    "RenderAbstraction",
    "color_meshes",
    "load_fused_features",
    "save_fused",
]
