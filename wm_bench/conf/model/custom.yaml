# A predictor of your own: python train.py model=custom model._target_=my_pkg.MyPredictor [+model.key=value]
# Any class with the Predictor attributes and predict(obs) works (kept as an analytic model); with the
# trainable interface (kind, forward_batch, loss | fit_batch + fit_end) it is trained like ours.
name: custom
_target_: ???
