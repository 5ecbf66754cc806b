site_name: sbi-manifold
site_description: Amortised simulation-based inference on manifolds, with Bayesian robotic grasping.
repo_name: sbi-manifold
theme:
  name: material
  features:
    - navigation.sections
    - content.code.copy
markdown_extensions:
  - admonition
  - pymdownx.superfences
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          options:
            show_source: false
            docstring_style: google
            members_order: source
nav:
  - Home: index.md
  - Installation: install.md
  - Tutorials:
      - Inference on the sphere and on SO(3): tutorials/manifold_inference.md
      - The grasp simulator: tutorials/grasp_simulator.md
      - The grasp prior: tutorials/grasp_prior.md
  - API reference:
      - Manifolds: api/manifolds.md
      - Distributions: api/distributions.md
      - Inference: api/inference.md
      - Diagnostics: api/diagnostics.md
      - Grasping simulator: api/grasping.md
