# Fly through a gate: the example task of docs "Add a task" (examples/tasks/gate.py), outside the package.
# Gymnasium's "module:EnvId" id imports the module, which registers the id. python train.py env=gate
defaults:
  - /env_schema@_here_
name: gate
id: examples.tasks.gate:DroneGate-v0
num_envs: 256
kwargs: {}
