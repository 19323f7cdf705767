"""Plant models and the :class:`Plant` LeafSystem that wraps any of them."""

from systems.plants.ackermann import Ackermann
from systems.plants.base import Equilibrium, OutputSpec, Plant, Plant_, PlantModel
from systems.plants.cart_pole import CartPole
from systems.plants.dc_motor import DcMotor, DcMotorCurrent, DiscreteMotor
from systems.plants.double_integrator import DoubleIntegrator
from systems.plants.holonomic import Holonomic
from systems.plants.linear import LinearPlant
from systems.plants.multicopter import Multicopter, MulticopterVelocity
from systems.plants.pendulum import Pendulum
from systems.plants.planar_arm import MakePlanarArmMultibody, PlanarArm, UnreachableError
from systems.plants.unicycle import Unicycle

__all__ = [
    "Ackermann",
    "CartPole",
    "DcMotor",
    "DcMotorCurrent",
    "DiscreteMotor",
    "DoubleIntegrator",
    "Equilibrium",
    "Holonomic",
    "LinearPlant",
    "MakePlanarArmMultibody",
    "Multicopter",
    "MulticopterVelocity",
    "OutputSpec",
    "Pendulum",
    "PlanarArm",
    "Plant",
    "PlantModel",
    "Plant_",
    "Unicycle",
    "UnreachableError",
]
