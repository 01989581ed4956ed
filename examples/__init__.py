"""Examples of code that lives outside the project and plugs into it (docs/predictors.md)."""
