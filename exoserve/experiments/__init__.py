"""The experiments: the paper's virtual gymnastics (gymnastics) and its figures
(gymnastics_figures). They import the planning layer and below.
"""
