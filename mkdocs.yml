# The documentation site: `make docs` builds it into site/ (python -m mkdocs build --strict -d site),
# `python -m mkdocs serve` previews it. tests/test_docs.py builds it with --strict, so a broken link,
# a missing anchor or a page left out of the navigation fails the test suite.
site_name: sumo-bev
site_description: A SUMO traffic-simulation testbed for learning driving policies from bird's-eye-view images
docs_dir: docs
site_dir: site
theme:
  name: material
  features:
    - navigation.sections
    - navigation.top
    - navigation.indexes
    - content.code.copy
    - search.highlight
  palette:
    primary: indigo

extra_css:
  - stylesheets/extra.css

markdown_extensions:
  - tables
  - admonition
  - attr_list
  - md_in_html
  - toc:
      permalink: true
  - pymdownx.highlight
  - pymdownx.superfences

# mkdocs >= 1.6: every problem is a warning, and --strict turns warnings into a failed build.
validation:
  nav:
    omitted_files: warn      # a page that exists but is not in `nav` (and not listed in not_in_nav below)
    not_found: warn          # a nav entry whose file does not exist
    absolute_links: warn
  links:
    not_found: warn          # a relative link to a file that is not in docs/
    anchors: warn            # a link to a #heading that the target page does not have
    absolute_links: warn
    unrecognized_links: warn # e.g. a link to a folder

# Generated Markdown tables (written by `python -m evaluation.evaluate` / `evaluation.vae_curves`,
# and the pipeline under results/reproduce/) and the lab notes' command list are built as pages,
# so the links to them from the results pages work, but they are raw tables, not part of the
# navigation: listed here they do not count as "omitted" pages. Everything else must be in `nav`.
not_in_nav: |
  /results/**/tables.md
  /results/**/*_tables.md
  /results/**/paired.md
  /results/**/paired_with_cpu.md
  /results/**/paired_across.md
  /results/vae/vae_heads.md

# Files left out of the built site: checkpoints (none are tracked under docs/, tests/test_repo_size.py
# holds that; a local `make reproduce` into docs/ would write some).
exclude_docs: |
  *.pt

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - The environment:
      - Overview and configuration: environment.md
      - Observation: observation.md
      - Actions and decision interval: actions.md
      - Reward: reward.md
      - Scenarios: scenarios.md
      - Bring your own map: own-map.md
  - The pipeline:
      - Dataset: dataset.md
      - Multi-head VAE: vae.md
      - Methods and training: methods-and-training.md
      - Shipped agents: shipped-agents.md
      - Evaluation and the pipeline: evaluation-and-pipeline.md
      - Running on a cluster: cluster.md
  - Performance: performance.md
  - Troubleshooting: troubleshooting.md
  - Code map: code-map.md
  - Results:
      - results/README.md
      - The paper's tables side by side: results/paper-tables.md
      - Which state does the DQN need?: results/which-state.md
      - What do the VAE heads learn?: results/vae-heads.md
      - "ours_aff: reading the gaps from the BEV": results/ours-aff.md
      - "Why the discrete SAC-AE and CURL stop driving": results/sac-collapse/README.md
      - "SAC-AE and CURL as their authors run them": results/pixel-baselines.md
      - What a bigger budget buys: results/budget.md
      - Generated reports:
          - The CPU run's report: results/reproduce/cpu/README.md
          - Its checkpoints (not in the repository): results/reproduce/cpu/checkpoints.md
          - Diagnostics: results/reproduce/cpu/diagnostics/README.md
          - The baselines run's report: results/reproduce/baselines/README.md
          - Its checkpoints (not in the repository): results/reproduce/baselines/checkpoints.md
          - The budget study's tables: results/budget/budget.md
          - "Its 45 k budget's report": results/budget/b45k/README.md
          - "Its 90 k budget's report": results/budget/b90k/README.md
          - "Its 180 k budget's report": results/budget/b180k/README.md
          - Its checkpoints (not in the repository): results/budget/checkpoints.md
      - Lab notes (archive):
          - Notes archive: results/notes.md
          - Agents: results/agents/README.md
          - VAE: results/vae/README.md
          - Methods: results/methods/README.md
          - Previous protocol: results/previous_protocol/README.md
