site_name: dpsac
site_description: Dual-Policy Soft Actor-Critic, SAC and TD3 in JAX for Gymnasium continuous control
docs_dir: docs
# CI builds with `mkdocs build --strict` (scripts/test.sh): a warning, a broken link or anchor fails it
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.footer
    - content.code.copy
  palette:
    primary: deep purple

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Results:
      - "Does DP-SAC beat SAC?": study/README.md
      - "The study's plan": study/plan.md
      - "The study's log": study/log.md
      - "At 1M steps, Walker2d-v5: the plan": study/walker2d-1m/plan.md
      - "At 1M steps, Walker2d-v5: the log": study/walker2d-1m/log.md
      - Trained agents: trained.md
  - The algorithm:
      - What DP-SAC changes: algorithm.md
      - The specification: specification.md
      - The paper's ambiguities: ambiguities.md
  - Training: training.md
  - Using a trained agent: using.md
  - Experiments:
      - Sweeps and reports: experiments.md
      - "Compare your variant with SAC, pre-registered": compare-your-variant.md
      - "The paper's grid on your cluster": cluster.md
      - A scaled reproduction: reproduction/README.md
      - "Measuring overestimation: the bias diagnostic": bias.md
      - "The overestimation study": overestimation/README.md
      - "Parity with Stable-Baselines3: the audit": parity.md
      - "Parity with Stable-Baselines3: the learning curves": parity/README.md
  - Reliability: reliability.md
  - Speed: speed.md
  - Reference:
      - Command line: cli.md
      - Python API: api.md
  - Contributing: contributing.md

# each study's full record, linked from its summary page; then the pages written by `dpsac report`, linked
# from the studies' pages
not_in_nav: |
  /study/earlier.md
  /study/table.md
  /study/aggregate.md
  /study/compare.md
  /study/bias.md
  /study/at-budget/table.md
  /study/at-budget/aggregate.md
  /study/at-budget/compare.md
  /study/at-budget/bias.md
  /study/at-steps/table.md
  /study/at-steps/aggregate.md
  /study/at-steps/compare.md
  /study/at-steps/bias.md
  /speed-appendix.md
  /reproduction/appendix.md
  /parity/appendix.md
  /overestimation/appendix.md
  /reproduction/table.md
  /reproduction/aggregate.md
  /parity/table.md
  /parity/aggregate.md
  /parity/compare.md
  /parity/compare-window.md
  /parity/hopper-sac-seeds-5-9/table.md
  /parity/hopper-sac-seeds-5-9/aggregate.md
  /parity/hopper-sac-seeds-5-9/compare.md
  /parity/hopper-sac-seeds-5-9/compare-window.md
  /parity/tanh-eps/table.md
  /parity/tanh-eps/aggregate.md
  /parity/tanh-eps/hopper/table.md
  /parity/tanh-eps/hopper/aggregate.md
  /parity/tanh-eps/hopper/compare.md
  /parity/tanh-eps/walker2d/table.md
  /parity/tanh-eps/walker2d/aggregate.md
  /parity/newdefault/table.md
  /parity/newdefault/aggregate.md
  /parity/newdefault/compare.md
  /parity/newdefault/bias.md
  /parity/td3/table.md
  /parity/td3/aggregate.md
  /parity/td3/compare.md
  /overestimation/table.md
  /overestimation/aggregate.md
  /overestimation/bias.md
  /overestimation/compare.md
  /overestimation/bias-window.md
  /overestimation/compare-window.md

markdown_extensions:
  - admonition
  - attr_list
  - tables
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

plugins:
  - search
  - mkdocstrings:
      handlers:
        python:
          paths: [src]
          options:
            extensions:
              - scripts/docs_api.py:DpsacAPI
            docstring_style: google
            docstring_section_style: table
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            heading_level: 3
            merge_init_into_class: true
            separate_signature: true
            show_signature_annotations: true
            signature_crossrefs: true
            members_order: source

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn
