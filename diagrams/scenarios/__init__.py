"""Scenario modules: each registers the scenarios the catalogue assigns it
(:mod:`modelfirst.diagrams.catalog`); the registry imports a module when one of its
scenarios first runs."""
