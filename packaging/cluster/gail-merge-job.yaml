# The merge of `train gail`'s stages into the bundle and Fig. 7/8, after
# gail-evaluation-indexed-job.yaml is Complete. A missing or foreign unit fails it, with the
# reason in its log, and no bundle is written.
apiVersion: batch/v1
kind: Job
metadata:
  name: gail-merge
spec:
  backoffLimit: 0
  template:
    spec:
      restartPolicy: Never
      containers:
        - name: merge
          image: lapsim-train:latest
          command: ["train", "merge", "/shared/gail", "--bundle", "/shared/gail/bundle"]
          volumeMounts:
            - { name: shared, mountPath: /shared }
      volumes:
        - name: shared
          persistentVolumeClaim: { claimName: gail-shared }
