"""Training side of zsg-serve: the ZSG network, its data, loss, training, evaluation,
few-shot fine-tuning and export to the model bundle the server loads."""
