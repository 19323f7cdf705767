"""Plant models and the :class:`Plant` LeafSystem that wraps any of them."""

from modelfirst.systems.plants.ackermann import Ackermann, MakeYawRateCar, YawRateLimit
from modelfirst.systems.plants.base import (
    BACKENDS,
    Equilibrium,
    OutputSpec,
    Plant,
    Plant_,
    PlantModel,
    SymbolicPlant,
    plant_state,
    set_plant_state,
    symbolic_dynamics,
)
from modelfirst.systems.plants.cart_pole import CartPole
from modelfirst.systems.plants.dc_motor import DcMotor, DcMotorCurrent, DiscreteMotor
from modelfirst.systems.plants.double_integrator import DoubleIntegrator
from modelfirst.systems.plants.holonomic import Holonomic
from modelfirst.systems.plants.linear import LinearPlant
from modelfirst.systems.plants.multicopter import (
    LandMode,
    MakeSimulatedCopter,
    Multicopter,
    MulticopterVelocity,
)
from modelfirst.systems.plants.pendulum import Pendulum
from modelfirst.systems.plants.planar_arm import MakePlanarArmMultibody, PlanarArm, UnreachableError
from modelfirst.systems.plants.unicycle import CascadedDiffDrive, Unicycle

__all__ = [
    "BACKENDS",
    "Ackermann",
    "CartPole",
    "CascadedDiffDrive",
    "DcMotor",
    "DcMotorCurrent",
    "DiscreteMotor",
    "DoubleIntegrator",
    "Equilibrium",
    "Holonomic",
    "LandMode",
    "LinearPlant",
    "MakePlanarArmMultibody",
    "MakeSimulatedCopter",
    "MakeYawRateCar",
    "Multicopter",
    "MulticopterVelocity",
    "OutputSpec",
    "Pendulum",
    "PlanarArm",
    "Plant",
    "PlantModel",
    "Plant_",
    "SymbolicPlant",
    "Unicycle",
    "UnreachableError",
    "YawRateLimit",
    "plant_state",
    "set_plant_state",
    "symbolic_dynamics",
]
