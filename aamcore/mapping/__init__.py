"""Mappings between the parameters of two models (METHOD.md §5, §7).

Importing the package imports every method's module, so that the registry of
:mod:`aamcore.mapping.base` (:func:`~aamcore.mapping.base.make_regressor`,
``Regressor.load``) knows every method whichever module a caller imports first.
"""

from aamcore.mapping import gp, linear, theobald  # noqa: F401  (each registers its methods)
