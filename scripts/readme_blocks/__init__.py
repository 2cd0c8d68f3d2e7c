"""The renderers of the generated blocks that scripts/render_readme.py fills, one module per part of the
results; each renderer reads files under results/ and returns Markdown."""
