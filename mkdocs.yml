# The docs site: `pip install -r docs/requirements.txt`, then `mkdocs build --strict`
# (what .ci/run does) or `mkdocs serve`. Pages are docs/; docs/hooks/ generates the CLI and
# component reference from the code at build time; tests/test_docs_site.py checks that the
# nav below names every page and only pages that exist.
site_name: callosum
site_description: Build, train and dissect neural-network models of bilateral (two-arm) motor coordination.
docs_dir: docs
strict: true

theme:
  name: material
  features:
    - navigation.sections
    - navigation.indexes
    - navigation.top
    - content.code.copy
    - search.highlight
  palette:
    - scheme: default
      toggle:
        icon: material/weather-night
        name: Dark mode
    - scheme: slate
      toggle:
        icon: material/weather-sunny
        name: Light mode

# what lives in docs/ but is no page: the build's own code and the docs' requirements
exclude_docs: |
  /hooks/
  /requirements.txt

hooks:
  - docs/hooks/generated.py

validation:
  omitted_files: warn
  absolute_links: warn
  unrecognized_links: warn
  anchors: warn

plugins:
  - search
  - mkdocstrings:
      default_handler: python
      handlers:
        python:
          # typings/callosum lays the installed package out in symlinks (callosum.framework ->
          # framework/, callosum.plugins -> plugins/), which static analysis needs: the
          # editable install maps those folders with an import hook griffe does not follow.
          paths: [typings]
          options:
            docstring_style: sphinx
            extensions:
              - docs/hooks/griffe_rest.py:RestRoles
            show_source: false
            show_root_heading: true
            show_root_full_path: true
            show_symbol_type_heading: true
            show_symbol_type_toc: true
            show_signature_annotations: true
            separate_signature: true
            signature_crossrefs: true
            members_order: source
            filters: public
            heading_level: 2
            merge_init_into_class: true

markdown_extensions:
  - admonition
  - attr_list
  - md_in_html
  - def_list
  - footnotes
  - tables
  - toc:
      permalink: true
  - pymdownx.details
  - pymdownx.highlight:
      anchor_linenums: true
  - pymdownx.inlinehilite
  - pymdownx.superfences
  - mdx_truly_sane_lists:
      nested_indent: 2
      truly_sane: false

nav:
  - Home: index.md
  - Getting started: getting-started.md
  - Concepts:
      - concepts/index.md
      - Study: concepts/study.md
      - Body: concepts/body.md
      - Task: concepts/task.md
      - Planner: concepts/planner.md
      - Architecture: concepts/architecture.md
      - Probe: concepts/probe.md
      - Executor: concepts/executor.md
      - The results schema: concepts/results.md
  - Tutorials:
      - tutorials/index.md
      - Write a study: tutorials/write-a-study.md
      - Write an architecture package: tutorials/write-an-architecture.md
      - Write a body: tutorials/write-a-body.md
      - Write a plugin: plugins.md
      - Query results with pandas: tutorials/query-with-pandas.md
      - Draw figures: tutorials/figures.md
      - Probe a network: tutorials/probe-a-network.md
      - Watch rollouts in rerun: tutorials/rerun.md
      - Tune a recipe: tutorials/tune-a-recipe.md
      - Dask, SLURM and PostgreSQL: tutorials/clusters.md
  - Results:
      - results/index.md
      - Planner: results/planner.md
      - Table 1: results/table1.md
      - Table 2: results/table2.md
      - Probe claims: results/probes.md
      - Beyond the dissertation: results/beyond.md
      - MotorNet's muscle arms: results/motornet.md
      - Other bodies: bodies.md
      - Benchmarks: benchmarks.md
  - Reference:
      - reference/index.md
      - callosum.api: reference/api.md
      - Plugin hooks: reference/hooks.md
      - Built-in components: reference/components.md
      - Command line: reference/cli.md
      - Code layout: reference/layout.md
  - Background:
      - Design: design.md
      - Decisions:
          - Index: decisions.md
          - The body, the planner, touch: decisions/body-and-planner.md
          - Tasks and data: decisions/tasks-and-data.md
          - Networks and training: decisions/training.md
          - Recurrent networks: decisions/recurrent.md
          - Probes: decisions/probes.md
          - Machines, databases, caches, provenance: decisions/machines-and-storage.md
          - Beyond the dissertation: decisions/beyond.md
          - The plugin API and the house: decisions/plugin-api.md
          - Recipe searches: decisions/recipe-searches.md
