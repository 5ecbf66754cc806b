site_name: sbi-manifold
site_description: Amortised simulation-based inference on manifolds, with Bayesian robotic grasping.
repo_name: sbi-manifold
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - content.code.copy
  # everything is served from the site itself: no web fonts, no scripts from elsewhere
  font: false
markdown_extensions:
  - admonition
  - attr_list
  - tables
  - pymdownx.superfences
  - toc:
      permalink: true
plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [.]
          options:
            extensions:
              - docs/griffe_rst.py:RstToMarkdown
            docstring_style: google
            docstring_options:
              # "a, b: description" documents two arguments at once, and the types are in
              # the signatures, so these two checks only produce noise.
              warn_unknown_params: false
              warn_missing_types: false
              returns_multiple_items: false
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            heading_level: 2
            members_order: source
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: false
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            filters: ["!^_"]
nav:
  - Home: index.md
  - Installation: install.md
  - Tutorials:
      - Inference on the sphere and on SO(3): tutorials/manifold_inference.md
      - The grasp simulator: tutorials/grasp_simulator.md
      - The grasp prior: tutorials/grasp_prior.md
      - Planning grasps, training, evaluation: tutorials/grasp_planning.md
      - Your own simulator on your own manifold: tutorials/own_problem.md
      - Writing a hand: tutorials/own_hand.md
  - API reference:
      - Manifolds: api/manifolds.md
      - Distributions: api/distributions.md
      - Inference: api/inference.md
      - Diagnostics: api/diagnostics.md
      - Plots: api/plots.md
      - Toy tasks: api/toy.md
      - Grasping simulator: api/grasping.md
exclude_docs: |
  make_figures.py
  griffe_rst.py
  refresh_outputs.py
