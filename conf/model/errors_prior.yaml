# Baseline of task=errors: P(erroneous) of a segment is its gesture's error rate over the
# training trials. Not a LightningModule: the fold runner dispatches on `name`.
name: errors_prior
