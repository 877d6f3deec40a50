"""Step-response features, paper reference values, ERLS-vs-Exudyn comparison, reports."""
