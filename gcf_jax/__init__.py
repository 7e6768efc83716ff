"""Geometric Contact Flows in JAX and Equinox."""

from . import (
    baselines as baselines,
    canonical as canonical,
    control as control,
    data as data,
    evaluate as evaluate,
    hamiltonians as hamiltonians,
    metrics as metrics,
    nn as nn,
    plot as plot,
    recipes as recipes,
)
from ._contact import (
    conformal_factor as conformal_factor,
    contact_conditions as contact_conditions,
    contact_residual as contact_residual,
    contact_vector_field as contact_vector_field,
)
from ._batch import Batch as Batch, make_batch as make_batch
from ._family import (
    AbstractModel as AbstractModel,
    ModelConfig as ModelConfig,
    families as families,
    make_model as make_model,
    register as register,
)
from ._checkpoint import load as load, save as save
from ._export import export_field as export_field
from ._coupling import CouplingMap as CouplingMap
from ._flow import (
    ContactFlow as ContactFlow,
    Contactomorphism as Contactomorphism,
    FlowConfig as FlowConfig,
    default_init_scale as default_init_scale,
)
from ._integrate import (
    integrate as integrate,
    latent_rollout as latent_rollout,
    latent_step as latent_step,
    rk4_step as rk4_step,
    splitting_step as splitting_step,
)
from ._loss import (
    DECODERS as DECODERS,
    GCFLoss as GCFLoss,
    agreement_loss as agreement_loss,
    gcf_loss as gcf_loss,
    goal_loss as goal_loss,
    reach_loss as reach_loss,
)
from ._model import GCF as GCF, GCFConfig as GCFConfig, single_member as single_member
from ._normaliser import Normaliser as Normaliser
from ._train import (
    TrainConfig as TrainConfig,
    TrainState as TrainState,
    TrainingInterrupted as TrainingInterrupted,
    fit as fit,
    make_optimizer as make_optimizer,
)
from ._trials import fit_trials as fit_trials, trial_mesh as trial_mesh
from .nn import count_params as count_params
from ._state import contact_form as contact_form, merge as merge, split as split

__version__ = "0.1.0"
