site_name: crazyflow-envs
site_description: Reinforcement-learning tasks for Crazyflie quadrotors on a batched, differentiable JAX simulator
repo_name: crazyflow-envs
docs_dir: docs
strict: true
exclude_docs: |
  _hooks/
  images/*.py
hooks:
  - docs/_hooks/check_docstrings.py
  - docs/_hooks/include_section.py

theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
    - search.suggest
  palette:
    - scheme: default
      toggle: {icon: material/brightness-7, name: Dark mode}
    - scheme: slate
      toggle: {icon: material/brightness-4, name: Light mode}

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - tables
  - toc:
      permalink: true
  - pymdownx.arithmatex:
      generic: true
  - pymdownx.details
  - pymdownx.highlight
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - pymdownx.tabbed:
      alternate_style: true
  - pymdownx.snippets:
      base_path: ["."]
      check_paths: true

extra_javascript:
  - javascripts/mathjax.js
  - https://cdn.jsdelivr.net/npm/mathjax@3/es5/tex-mml-chtml.js

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          paths: ["."]
          options:
            extensions:
              - docs/_hooks/griffe_comments.py:TrailingComments
            docstring_style: google
            show_source: false
            show_root_heading: true
            show_root_full_path: false
            show_symbol_type_heading: true
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            filters: ["!^_"]

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The simulator:
      - simulator/index.md
      - Dynamics models: simulator/dynamics.md
      - Control modes and frequencies: simulator/control.md
      - Body-rate control: simulator/body-rate.md
      - Integrators: simulator/integrators.md
      - Pipelines and custom stages: simulator/pipelines.md
      - Add a dynamics model: simulator/add-dynamics.md
      - Add a controller: simulator/add-controller.md
      - Differentiating through the sim: simulator/gradients.md
      - Scene and sensors: simulator/scene.md
      - Sampling MPC: simulator/sampling-mpc.md
      - System identification: simulator/sysid.md
  - Tasks:
      - tasks/index.md
      - DroneReachPos-v0: tasks/reach_pos.md
      - DroneReachVel-v0: tasks/reach_vel.md
      - DroneLanding-v0: tasks/landing.md
      - DroneFigureEightTrajectory-v0: tasks/figure_eight.md
      - Add a task: tasks/add-task.md
  - Swarm: swarm.md
  - Training with Hydra: training.md
  - Use with your RL library: rl-libraries.md
  - 'JAX: functional interface': jax-functional.md
  - Deploy a policy: deploy.md
  - Inspecting rollouts with rerun: rerun.md
  - Benchmarks: benchmarks.md
  - Reliability: reliability.md
  - API reference:
      - sim: api/sim.md
      - crazyflow_envs: api/crazyflow_envs.md
      - agents: api/agents.md
