"""Gymnasium and PettingZoo tasks for Crazyflie quadrotors; importing registers every env id."""

from crazyflow_envs.registration import ENV_IDS, register_all

register_all()

__all__ = ["ENV_IDS"]
