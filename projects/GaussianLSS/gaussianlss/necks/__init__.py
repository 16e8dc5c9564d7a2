from .align_concat_neck import AlignConcatNeck

__all__ = ['AlignConcatNeck']
